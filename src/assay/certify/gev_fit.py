"""`GEVFit`, a fitted GEV distribution of block maxima, and its tolerance bounds.

A fit is a value: its point estimate, standard errors (MLE: inverse Hessian; Bayes: posterior
sd), the posterior draws of a Bayesian fit, and the bound rules (``"coherent"``, ``"paper"``,
``"order"``) that turn it into an upper tolerance bound. `assay.certify.gev.fit_gev` makes one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import scipy.stats
from jaxtyping import ArrayLike

from assay.certify.fit_methods import MLE
from assay.certify.gev_distribution import (
    _gev_np,
    gev_cdf,
    gev_endpoint,
    gev_logpdf,
    gev_quantile,
)
from assay.certify.gev_profile import _Profile, _profile_limit, _profile_of
from assay.certify.records import Record

__all__ = ["GEVFit", "Rule", "order_statistic_index"]

Rule = Literal["coherent", "paper", "order"]


def order_statistic_index(n: int, content: float, confidence: float) -> int | None:
    """Wilks' distribution-free upper tolerance bound: which order statistic to use.

    The k-th smallest of n i.i.d. values, X_(k), exceeds the ``content`` quantile with probability
    ``P(Binomial(n, content) <= k - 1)``. Returns the smallest such k reaching ``confidence``,
    or ``None`` when even the sample maximum is not enough (k > n).

    Args:
        n: sample size.
        content: fraction of the population to lie below the bound, in (0, 1].
        confidence: required probability, in (0, 1).

    Returns:
        The 1-based index k, or None.

    Example:
        >>> order_statistic_index(200, 0.97, 0.97)
        199
        >>> order_statistic_index(50, 0.97, 0.97) is None
        True
    """
    _check_content_confidence(content, confidence)
    ks = np.arange(1, n + 1)
    ok = scipy.stats.binom.cdf(ks - 1, n, content) >= confidence
    if not ok.any():
        return None
    return int(ks[np.argmax(ok)])


def _check_content_confidence(content: float, confidence: float) -> None:
    if not (0.0 < content <= 1.0):
        raise ValueError(f"content must be in (0, 1], got {content!r}")
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")


def _upper_quantile(values: np.ndarray, q: float) -> float:
    """Linear-interpolation quantile that tolerates +inf values (inf when a neighbour is inf)."""
    v = np.sort(np.asarray(values, dtype=np.float64))
    pos = q * (v.size - 1)
    lo, hi = math.floor(pos), math.ceil(pos)
    if not math.isfinite(v[hi]):
        return math.inf
    return float(v[lo] + (pos - lo) * (v[hi] - v[lo]))


@dataclass(frozen=True, eq=False)
class GEVFit(Record):
    """A fitted GEV distribution of block maxima.

    Attributes:
        method: the name of the method that made the fit, ``"mle"`` (`MLE`) or ``"bayes"``
            (`Bayes`).
        mu: location (MLE estimate, or posterior median).
        sigma: scale.
        xi: shape, Coles' convention (``xi < 0``: bounded upper tail).
        se_mu: standard error of mu (MLE: inverse Hessian; Bayes: posterior sd).
        se_sigma: standard error of sigma.
        se_xi: standard error of xi.
        nll: negative log-likelihood of the data at (mu, sigma, xi).
        n: number of maxima fitted.
        data: the maxima.
        samples: posterior draws ``{"mu", "sigma", "xi"}`` (Bayes), else None.
        cov: 3x3 covariance of (mu, sigma, xi) (MLE: inverse Hessian; Bayes: posterior).
        diagnostics: JSON-serialisable figures about the fit (optimizer or sampler).
        warnings: plain-language concerns about the fit; empty when none.

    Example:
        >>> from assay.certify.gev import fit_gev
        >>> from assay.certify.gev_distribution import gev_sample
        >>> x = np.asarray(gev_sample(jax.random.key(1), 0.0, 1.0, -0.2, (200,)))
        >>> fit = fit_gev(x)
        >>> bool(fit.bound(0.97, 0.97) > fit.quantile(0.97))
        True
    """

    method: str
    mu: float
    sigma: float
    xi: float
    se_mu: float
    se_sigma: float
    se_xi: float
    nll: float
    n: int
    data: np.ndarray
    samples: dict[str, np.ndarray] | None = None
    cov: np.ndarray | None = None
    diagnostics: dict[str, Any] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    # ---- point-estimate distribution ----
    def cdf(self, x: ArrayLike) -> np.ndarray:
        """CDF at the point estimate."""
        return _gev_np(gev_cdf, x, self.mu, self.sigma, self.xi)

    def logpdf(self, x: ArrayLike) -> np.ndarray:
        """Log density at the point estimate."""
        return _gev_np(gev_logpdf, x, self.mu, self.sigma, self.xi)

    def quantile(self, p: ArrayLike) -> np.ndarray:
        """Quantile function at the point estimate."""
        return _gev_np(gev_quantile, p, self.mu, self.sigma, self.xi)

    # ---- uncertainty ----
    def prob_bounded(self) -> float:
        """P(xi < 0).

        Bayes: the fraction of posterior draws with xi < 0. MLE: the normal approximation
        ``Phi(-xi_hat / se_xi)`` (a one-sided Wald p-value turned around).
        """
        if self.samples is not None:
            return float(np.mean(self.samples["xi"] < 0.0))
        if not (math.isfinite(self.se_xi) and self.se_xi > 0):
            return float(self.xi < 0.0)
        return float(scipy.stats.norm.cdf(-self.xi / self.se_xi))

    def level_params(self, level: float) -> tuple[float, float, float]:
        """The paper's "level" GEVD parameters (mu*, sigma*, xi*).

        Bayes: the ``level`` quantile of each parameter's marginal posterior. MLE: estimate
        plus ``z_level`` standard errors for each (sigma floored at a tiny positive value).
        """
        if not (0.0 < level < 1.0):
            raise ValueError(f"level must be in (0, 1), got {level!r}")
        if self.samples is not None:
            s = self.samples
            return tuple(float(np.quantile(s[k], level)) for k in ("mu", "sigma", "xi"))  # type: ignore[return-value]
        zq = float(scipy.stats.norm.ppf(level))
        sigma = max(self.sigma + zq * self.se_sigma, 1e-12 * self.sigma)
        return (self.mu + zq * self.se_mu, sigma, self.xi + zq * self.se_xi)

    def _profile(self, quantity: str, content: float) -> tuple[_Profile, float, float, float]:
        """Profile object, standardization (loc, scale) and the standardized estimate (the
        diagnostics' profile figure draws it)."""
        return _profile_of(self, quantity, content)

    def profile_interval(
        self,
        quantity: Literal["quantile", "endpoint"] = "quantile",
        content: float = 0.97,
        level: float = 0.95,
    ) -> tuple[float, float]:
        """Two-sided profile-likelihood interval (Coles 2001, sec. 2.6.6) for a quantity.

        Args:
            quantity: ``"quantile"`` (the ``content`` quantile of the block maximum) or
                ``"endpoint"`` (the upper end point mu - sigma/xi, inf when xi >= 0).
            content: probability of the quantile (ignored for the end point).
            level: coverage of the interval, in (0, 1).

        Returns:
            (lower, upper); the upper limit may be inf.

        Raises:
            ValueError: for a Bayesian fit, an unknown quantity or a level outside (0, 1).
        """
        if self.method != MLE.name:
            raise ValueError(
                f"profile_interval needs a maximum-likelihood fit, got method={self.method!r}; "
                "use fit_gev(data, method='mle')"
            )
        if quantity not in ("quantile", "endpoint"):
            raise ValueError(f"quantity must be 'quantile' or 'endpoint', got {quantity!r}")
        if not (0.0 < level < 1.0):
            raise ValueError(f"level must be in (0, 1), got {level!r}")
        if quantity == "quantile" and not (0.0 < content < 1.0):
            raise ValueError(f"content must be in (0, 1) for a quantile, got {content!r}")
        crit = float(scipy.stats.chi2.ppf(level, 1)) / 2.0
        return (
            _profile_limit(self, quantity, content, crit, -1),
            _profile_limit(self, quantity, content, crit, +1),
        )

    # ---- bounds ----
    def bound(
        self, content: float = 0.97, confidence: float = 0.97, rule: Rule = "coherent"
    ) -> float | None:
        """Upper tolerance bound B: with ``confidence``, a fraction ``content`` of maxima <= B.

        Rules:
            ``"coherent"``: Bayes, the ``confidence`` quantile over posterior draws of each draw's
            ``content`` quantile; MLE, the profile-likelihood one-sided upper confidence limit of
            the ``content`` quantile (chi^2_1 quantile at ``2 confidence - 1``). ``content = 1``
            bounds the end point (inf when not bounded at that confidence).
            ``"paper"``: the end point of the ``level_params(confidence)`` GEVD when its xi < 0,
            else its ``content`` quantile (the paper authors' construction).
            ``"order"``: Wilks' distribution-free order statistic; None when there are too few
            maxima.

        Args:
            content: fraction of blocks whose maximum the bound must cover, in (0, 1].
            confidence: confidence level, in (0, 1).
            rule: one of the above.

        Returns:
            The bound (possibly inf), or None for the order rule with too few maxima.

        Raises:
            ValueError: unknown rule or content/confidence out of range.
        """
        _check_content_confidence(content, confidence)
        if rule == "order":
            k = order_statistic_index(self.n, content, confidence)
            return None if k is None else float(np.sort(self.data)[k - 1])
        if rule == "paper":
            mu, sigma, xi = self.level_params(confidence)
            if xi < 0.0:
                return float(_gev_np(gev_endpoint, mu, sigma, xi))
            return float(_gev_np(gev_quantile, content, mu, sigma, xi))
        if rule != "coherent":
            raise ValueError(f"rule must be 'coherent', 'paper' or 'order', got {rule!r}")
        if self.samples is not None:
            s = self.samples
            if content == 1.0:
                per_draw = _gev_np(gev_endpoint, s["mu"], s["sigma"], s["xi"])
            else:
                per_draw = _gev_np(gev_quantile, content, s["mu"], s["sigma"], s["xi"])
            return _upper_quantile(per_draw, confidence)
        crit = float(scipy.stats.chi2.ppf(2.0 * confidence - 1.0, 1)) / 2.0
        quantity = "endpoint" if content == 1.0 else "quantile"
        return _profile_limit(self, quantity, content, crit, +1)

    def endpoint_bound(self, confidence: float = 0.97) -> float:
        """Upper confidence bound on the end point; inf when not credibly bounded."""
        b = self.bound(1.0, confidence, "coherent")
        assert b is not None
        return b
