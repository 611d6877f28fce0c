"""Held-out soundness checks of a GEV fit: one-sided Kolmogorov-Smirnov tests.

The paper (Dawson & Fan 2022, appendix Tables III-IV) compares the ``level`` (97%) GEVD and the
``1 - level`` (3%) GEVD with block maxima by one-sided KS tests. It stated the null hypotheses as
the problem ("the 97% GEVD under-estimates worst-case performance") and read a rejection as
evidence of soundness. A KS test cannot do that: its null is always that one CDF lies on one side of
the other, and not rejecting is not evidence of anything. Here the framing is the sound one:

* "false optimism": H0 = the ``level`` GEVD is not optimistic, i.e. held-out maxima are not
  stochastically larger than it. scipy's ``kstest(x, cdf, alternative="less")`` tests exactly
  this: its null is ``F_data(x) >= G(x)`` for all x and its alternative ``F_data(x) < G(x)``
  somewhere, i.e. the data are stochastically larger than G (statistic ``max(G - F_data)``).
* "conservatism": H0 = the ``1 - level`` GEVD is not conservative, i.e. held-out maxima are not
  stochastically smaller than it: ``alternative="greater"`` (alternative ``F_data > G``).

Rejecting either null is evidence of a PROBLEM with the certificate. The maxima tested must not
have been used in the fit (the paper's authors tested on the fitting data).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.stats
from jaxtyping import ArrayLike

from assay.certify.gev import GEVFit, gev_cdf

__all__ = ["KSRow", "Soundness", "ks_soundness"]


@dataclass(frozen=True)
class KSRow:
    """One one-sided KS test.

    Attributes:
        name: ``"false optimism"`` or ``"conservatism"``.
        null_hypothesis: the null in words.
        alternative: scipy's ``alternative`` argument used.
        params: (mu, sigma, xi) of the GEVD tested.
        statistic: the one-sided KS statistic.
        p_value: its p-value.
        rejected: whether p < alpha.
        conclusion: what the result means, in words.
    """

    name: str
    null_hypothesis: str
    alternative: str
    params: tuple[float, float, float]
    statistic: float
    p_value: float
    rejected: bool
    conclusion: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "name": self.name,
            "null_hypothesis": self.null_hypothesis,
            "alternative": self.alternative,
            "params": list(self.params),
            "statistic": self.statistic,
            "p_value": self.p_value,
            "rejected": self.rejected,
            "conclusion": self.conclusion,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> KSRow:
        """Inverse of `to_dict`."""
        p = d["params"]
        return cls(
            name=str(d["name"]),
            null_hypothesis=str(d["null_hypothesis"]),
            alternative=str(d["alternative"]),
            params=(float(p[0]), float(p[1]), float(p[2])),
            statistic=float(d["statistic"]),
            p_value=float(d["p_value"]),
            rejected=bool(d["rejected"]),
            conclusion=str(d["conclusion"]),
        )


@dataclass(frozen=True)
class Soundness:
    """Both KS rows for one fit and one held-out sample.

    Attributes:
        rows: (false optimism, conservatism).
        level: the upper level (the lower GEVD is at ``1 - level``).
        alpha: significance level.
        n_holdout: number of held-out maxima.
    """

    rows: tuple[KSRow, KSRow]
    level: float
    alpha: float
    n_holdout: int

    @property
    def optimistic(self) -> bool:
        """Whether the upper GEVD was found falsely optimistic."""
        return self.rows[0].rejected

    @property
    def conservative(self) -> bool:
        """Whether the lower GEVD was found conservative."""
        return self.rows[1].rejected

    @property
    def sound(self) -> bool:
        """No evidence of false optimism (conservatism is wasteful, not unsound)."""
        return not self.optimistic

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "rows": [r.to_dict() for r in self.rows],
            "level": self.level,
            "alpha": self.alpha,
            "n_holdout": self.n_holdout,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Soundness:
        """Inverse of `to_dict`."""
        rows = d["rows"]
        return cls(
            rows=(KSRow.from_dict(rows[0]), KSRow.from_dict(rows[1])),
            level=float(d["level"]),
            alpha=float(d["alpha"]),
            n_holdout=int(d["n_holdout"]),
        )


def _cdf(params: tuple[float, float, float]) -> Any:
    mu, sigma, xi = params

    def cdf(x: np.ndarray) -> np.ndarray:
        import jax

        with jax.enable_x64(True):
            return np.asarray(gev_cdf(np.asarray(x, dtype=np.float64), mu, sigma, xi))

    return cdf


def ks_soundness(
    fit: GEVFit, holdout: ArrayLike, level: float = 0.97, alpha: float = 0.05
) -> Soundness:
    """One-sided KS tests of the ``level`` and ``1 - level`` GEVDs against held-out maxima.

    See the module docstring for the hypotheses: rejecting "false optimism" means the held-out
    maxima are stochastically larger than the ``level`` GEVD (the certificate is optimistic);
    rejecting "conservatism" means they are stochastically smaller than the ``1 - level`` GEVD.

    Args:
        fit: a GEV fit (MLE or Bayes) of block maxima NOT including ``holdout``.
        holdout: 1-D held-out block maxima (at least 5).
        level: the upper level, in (0.5, 1).
        alpha: significance level, in (0, 1).

    Returns:
        A `Soundness` with both rows.

    Raises:
        ValueError: bad holdout, level or alpha.

    Example:
        >>> import jax
        >>> from assay.certify.gev import fit_gev, gev_sample
        >>> x = np.asarray(gev_sample(jax.random.key(0), 0.0, 1.0, -0.1, (400,)))
        >>> s = ks_soundness(fit_gev(x[:200]), x[200:])
        >>> s.optimistic
        False
    """
    x = np.asarray(holdout)
    if x.ndim != 1 or x.size < 5:
        raise ValueError(f"holdout must be 1-D with at least 5 maxima, got shape {x.shape}")
    if not np.issubdtype(x.dtype, np.number) or not np.all(np.isfinite(x)):
        raise ValueError("holdout must be finite numbers")
    if not (0.5 < level < 1.0):
        raise ValueError(f"level must be in (0.5, 1), got {level!r}")
    if not (0.0 < alpha < 1.0):
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
    x = x.astype(np.float64)
    pct_hi, pct_lo = f"{100 * level:g}%", f"{100 * (1 - level):g}%"

    hi = fit.level_params(level)
    r = scipy.stats.kstest(x, _cdf(hi), alternative="less")
    rejected = bool(r.pvalue < alpha)
    optimism = KSRow(
        name="false optimism",
        null_hypothesis=f"the {pct_hi} GEVD is not optimistic: held-out maxima are not "
        "stochastically larger than it",
        alternative="less",
        params=hi,
        statistic=float(r.statistic),
        p_value=float(r.pvalue),
        rejected=rejected,
        conclusion=(
            f"Reject: held-out maxima exceed the {pct_hi} GEVD; the bound may be optimistic"
            if rejected
            else f"No evidence that the {pct_hi} GEVD under-estimates held-out maxima"
        ),
    )
    lo = fit.level_params(1.0 - level)
    r = scipy.stats.kstest(x, _cdf(lo), alternative="greater")
    rejected = bool(r.pvalue < alpha)
    conservatism = KSRow(
        name="conservatism",
        null_hypothesis=f"the {pct_lo} GEVD is not conservative: held-out maxima are not "
        "stochastically smaller than it",
        alternative="greater",
        params=lo,
        statistic=float(r.statistic),
        p_value=float(r.pvalue),
        rejected=rejected,
        conclusion=(
            f"Reject: held-out maxima fall below the {pct_lo} GEVD; the fit is conservative"
            if rejected
            else f"No evidence that the {pct_lo} GEVD over-estimates held-out maxima"
        ),
    )
    return Soundness((optimism, conservatism), float(level), float(alpha), int(x.size))
