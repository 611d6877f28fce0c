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

import jax
import numpy as np
import scipy.stats
from jaxtyping import ArrayLike

from assay.certify.gev import GEVFit
from assay.certify.gev_distribution import gev_cdf
from assay.certify.records import Record

__all__ = ["KSRow", "Soundness", "ks_soundness"]


@dataclass(frozen=True)
class KSRow(Record):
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


@dataclass(frozen=True)
class Soundness(Record):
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


def _cdf(params: tuple[float, float, float]) -> Any:
    mu, sigma, xi = params

    def cdf(x: np.ndarray) -> np.ndarray:
        with jax.enable_x64(True):
            return np.asarray(gev_cdf(np.asarray(x, dtype=np.float64), mu, sigma, xi))

    return cdf


_TESTS = (
    (
        "false optimism",
        "less",
        "the {pct} GEVD is not optimistic: held-out maxima are not stochastically larger than it",
        "Reject: held-out maxima exceed the {pct} GEVD; the bound may be optimistic",
        "No evidence that the {pct} GEVD under-estimates held-out maxima",
    ),
    (
        "conservatism",
        "greater",
        "the {pct} GEVD is not conservative: held-out maxima are not stochastically smaller "
        "than it",
        "Reject: held-out maxima fall below the {pct} GEVD; the fit is conservative",
        "No evidence that the {pct} GEVD over-estimates held-out maxima",
    ),
)
"""The two tests, of the ``level`` and the ``1 - level`` GEVD: (name, scipy's alternative, the
null hypothesis, the conclusion on rejecting it, the conclusion otherwise), ``{pct}`` standing
for the GEVD's level in percent."""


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
        >>> from assay.certify.gev import fit_gev
        >>> from assay.certify.gev_distribution import gev_sample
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
    rows = []
    for tested, (name, alternative, null, reject, keep) in zip(
        (level, 1.0 - level), _TESTS, strict=True
    ):
        params = fit.level_params(tested)
        r = scipy.stats.kstest(x, _cdf(params), alternative=alternative)
        rejected = bool(r.pvalue < alpha)
        pct = f"{100 * tested:g}%"
        rows.append(
            KSRow(
                name=name,
                null_hypothesis=null.format(pct=pct),
                alternative=alternative,
                params=params,
                statistic=float(r.statistic),
                p_value=float(r.pvalue),
                rejected=rejected,
                conclusion=(reject if rejected else keep).format(pct=pct),
            )
        )
    optimism, conservatism = rows
    return Soundness((optimism, conservatism), float(level), float(alpha), int(x.size))
