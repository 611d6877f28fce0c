"""`POTFit` and `POTBound`: a fitted peaks-over-threshold model and its bound.

A `POTFit` holds the exceedance rate and the GPD tail above a threshold (`assay.certify.pot.
fit_pot` makes one); `POTFit.bound` is the profile-likelihood upper confidence limit of the
block-maximum quantile over the joint binomial x GPD likelihood (`_profile_upper`), its search
step sized by the delta method (`_delta_se`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize
import scipy.stats
from jaxtyping import ArrayLike, Float

from assay.certify.gev_likelihood import _minimize, _padded
from assay.certify.pot_gpd import (
    _BUCKET,
    _LBFGSB_OPTIONS,
    _XI_BOUNDS,
    _block_quantile_excess,
    _gpd_nll_jit,
    _log_tail_probability,
    _np,
    _profile_vg,
    gpd_survival,
)
from assay.certify.pot_stability import StabilityTable
from assay.certify.records import Record

__all__ = ["POTBound", "POTFit"]

_BOUND_METHOD = (
    "profile likelihood of the block-maximum quantile over the joint binomial x GPD "
    "likelihood of (zeta, sigma, xi); one-sided upper limit, chi-square(1) cut at "
    "2 * confidence - 1"
)


@dataclass(frozen=True)
class POTBound(Record):
    """An upper confidence bound on a block-maximum quantile from a `POTFit`.

    Attributes:
        value: the bound (possibly inf), or None when the model does not reach the quantile.
        estimate: the maximum-likelihood quantile, or None likewise.
        content: the quantile's probability: the bound covers this fraction of blocks' maxima.
        confidence: the one-sided confidence level.
        block_size: runs per block.
        method: how the limit was computed, in words.
        regular: the fit's `POTFit.regular`; when False the value is not a reliable bound
            (fall back to the block-maximum GEV).
        reason: why there is no value (None when there is one).
        warnings: the fit's warnings.
    """

    value: float | None
    estimate: float | None
    content: float
    confidence: float
    block_size: int
    method: str
    regular: bool = True
    reason: str | None = None
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False)
class POTFit(Record):
    """A peaks-over-threshold fit: exceedance rate and GPD tail of runs above a threshold.

    Above ``threshold`` u the model is ``P(run > x) = zeta (1 + xi (x - u) / sigma)^(-1/xi)``.

    Attributes:
        threshold: u; runs strictly above it are exceedances.
        threshold_choice: ``"automatic"`` (the stability rule) or ``"given"``.
        u_min: lowest threshold the kept runs allow (every run above it was kept);
            ``-inf`` when every run was kept.
        exceedances: N_u, runs above u.
        n: N, all runs (blocks * block_size).
        blocks: number of blocks.
        block_size: runs per block.
        kept: runs kept per block (k).
        zeta: exceedance rate N_u / N.
        se_zeta: its binomial standard error ``sqrt(zeta (1 - zeta) / N)``.
        sigma: GPD scale at u.
        se_sigma: its standard error (inverse observed information).
        xi: GPD shape (``xi < 0``: bounded tail).
        se_xi: its standard error.
        cov: 2x2 covariance of (sigma, xi); zeta is independent of both.
        nll: joint negative log-likelihood at the estimate: the binomial count (without its
            constant binomial coefficient) plus the GPD excesses.
        regular: False when the fit is not a regular maximum (xi on the search limit, at or
            below -1, or an information matrix that is not positive definite).
        warnings: plain-language concerns; empty when none.
        stability: the stability table over candidate thresholds.
        excesses: the excesses x - u, descending.
        diagnostics: optimizer figures (convergence, gradient).

    Example:
        >>> from assay.certify.pot import fit_pot, top_order_statistics
        >>> top = top_order_statistics(jax.random.key(0), blocks=200, block_size=100, k=16,
        ...                            tail_quantile=lambda s: s ** -0.25)
        >>> fit = fit_pot(top, block_size=100)
        >>> bool(abs(fit.xi - 0.25) < 4 * fit.se_xi)
        True
    """

    threshold: float
    threshold_choice: str
    u_min: float
    exceedances: int
    n: int
    blocks: int
    block_size: int
    kept: int
    zeta: float
    se_zeta: float
    sigma: float
    se_sigma: float
    xi: float
    se_xi: float
    cov: Float[np.ndarray, "2 2"]
    nll: float
    regular: bool
    warnings: tuple[str, ...]
    stability: StabilityTable
    excesses: Float[np.ndarray, " n"]
    diagnostics: dict[str, Any] = field(default_factory=dict)

    @property
    def sigma_star(self) -> float:
        """Modified scale ``sigma - xi u`` (threshold-invariant when the GPD holds)."""
        return self.sigma - self.xi * self.threshold

    @property
    def endpoint(self) -> float:
        """The fitted tail's end point ``u - sigma / xi`` when xi < 0, else inf.

        An extrapolation of the fitted model, never a fact about the metric: a shape estimate
        below zero is compatible with unbounded tails unless its upper confidence limit is
        below zero too, and even then the model may not hold beyond the data.
        """
        if self.xi < 0.0:
            return self.threshold - self.sigma / self.xi
        return math.inf

    def survival(self, x: ArrayLike) -> np.ndarray:
        """Model probability ``P(run > x)`` for x >= u (NaN below u, where the model is silent).

        Args:
            x: points.

        Returns:
            The survival probabilities.
        """
        x = np.asarray(x, dtype=np.float64)
        s = self.zeta * _np(gpd_survival, x - self.threshold, self.sigma, self.xi)
        return np.where(x >= self.threshold, s, np.nan)

    def quantile(self, content: float = 0.97) -> float | None:
        """Maximum-likelihood ``content`` quantile of the maximum of ``block_size`` runs.

        Args:
            content: probability, in (0, 1).

        Returns:
            The quantile, or None when it lies at or below the threshold (outside the model).
        """
        _check_content(content)
        g = math.log(self.zeta) - _log_tail_probability(content, self.block_size)
        if g <= 0.0:
            return None
        return self.threshold + float(_np(_block_quantile_excess, g, self.sigma, self.xi))

    def bound(self, content: float = 0.97, confidence: float = 0.97) -> POTBound:
        """Upper confidence bound B on the ``content`` quantile of the block maximum.

        With confidence ``confidence``, at least a fraction ``content`` of blocks of
        ``block_size`` runs have their maximum at or below B. The limit is the profile
        likelihood's: the largest quantile q whose profile deviance
        ``2 (min nll given x_c = q - min nll)`` stays below the chi-square(1) quantile at
        ``2 confidence - 1``, profiling over (zeta, xi) with sigma fixed by q. It is inf when the
        profile never rises that far (a tail too heavy to bound).

        Args:
            content: fraction of blocks whose maximum the bound must cover, in (0, 1).
            confidence: one-sided confidence, in [0.5, 1).

        Returns:
            A `POTBound`; its value is None, with a reason, when the quantile lies at or below
            the threshold (use the block-maximum GEV there).

        Raises:
            ValueError: content or confidence out of range.

        Example:
            >>> from assay.certify.pot import fit_pot, top_order_statistics
            >>> top = top_order_statistics(jax.random.key(1), blocks=200, block_size=100,
            ...                            k=16, tail_quantile=lambda s: -np.log(s))
            >>> b = fit_pot(top, block_size=100).bound(0.97, 0.97)
            >>> bool(b.value > b.estimate)
            True
        """
        _check_content(content)
        if not (0.5 <= confidence < 1.0):
            raise ValueError(
                f"confidence must be in [0.5, 1) for a one-sided upper limit, got {confidence!r}"
            )
        log_pc = _log_tail_probability(content, self.block_size)
        estimate = self.quantile(content)
        value, reason = None, None
        if estimate is None:
            reason = (
                f"the {content:g} quantile of the maximum of {self.block_size} runs has "
                f"exceedance probability {math.exp(log_pc):.3g} per run, above the threshold's "
                f"rate zeta = {self.zeta:.3g}: it lies below the threshold u = "
                f"{self.threshold:.6g}, where the tail model does not reach; use the "
                "block-maximum (GEV) bound"
            )
        else:
            crit = float(scipy.stats.chi2.ppf(2.0 * confidence - 1.0, 1)) / 2.0
            with jax.enable_x64(True):
                value = _profile_upper(self, log_pc, estimate, crit)
        return POTBound(
            value=value,
            estimate=estimate,
            content=content,
            confidence=confidence,
            block_size=self.block_size,
            method=_BOUND_METHOD,
            regular=self.regular,
            reason=reason,
            warnings=self.warnings,
        )


def _check_content(content: float) -> None:
    if not (0.0 < content < 1.0):
        raise ValueError(f"content must be in (0, 1), got {content!r}")


# --------------------------------------------------------------------------------------------
# Profile likelihood of the block-maximum quantile
# --------------------------------------------------------------------------------------------


def _profile_upper(fit: POTFit, log_pc: float, estimate: float, crit: float) -> float:
    """Upper limit where the joint profile nll rises ``crit`` above its minimum."""
    scale = float(np.mean(fit.excesses))
    # The stability table's bucket: one compiled profile per table size, whichever u is chosen.
    zw = _padded(fit.excesses / scale, int(np.max(fit.stability.exceedances, initial=0)), _BUCKET)
    log_zeta_hat = math.log(fit.zeta)
    n_u = fit.exceedances
    aux = jnp.asarray([log_zeta_hat, log_pc, float(n_u), float(fit.n - n_u)])
    w_low = log_pc - log_zeta_hat + 1e-9
    bounds = [(w_low, -log_zeta_hat), _XI_BOUNDS]
    nll_min = float(_gpd_nll_jit(jnp.asarray([fit.sigma / scale, fit.xi]), zw))
    q_hat = (estimate - fit.threshold) / scale
    phi_hat = np.array([0.0, fit.xi])
    cache: dict[float, np.ndarray] = {q_hat: phi_hat}

    def profile(q: float) -> float:
        nearest = min(cache, key=lambda v: abs(v - q))
        starts = [cache[nearest], phi_hat, np.array([0.0, 0.0])]
        res = _minimize(
            _profile_vg,
            starts,
            bounds,
            jnp.asarray(q),
            aux,
            zw,
            first=True,
            options=_LBFGSB_OPTIONS,
        )
        if res is None:
            return math.inf
        cache[q] = np.asarray(res.x, dtype=np.float64)
        return float(res.fun)

    base = min(nll_min, profile(q_hat))
    if crit <= 0.0:  # confidence 0.5: the limit is the estimate
        return estimate
    step = _delta_se(fit, log_pc) / scale * math.sqrt(2.0 * crit)
    if not (math.isfinite(step) and step > 0.0):
        step = 0.5 * fit.sigma / scale
    lo, hi = q_hat, q_hat + step
    for _ in range(60):
        if profile(hi) - base >= crit:
            break
        lo, hi = hi, q_hat + 2.0 * (hi - q_hat)
    else:
        return math.inf

    def root(q: float) -> float:
        return profile(q) - base - crit

    if root(lo) >= 0.0:  # an optimizer's stop moved the profile; the bracket's low end holds
        return fit.threshold + scale * lo
    q = scipy.optimize.brentq(root, lo, hi, xtol=1e-9 * max(1.0, abs(hi)), rtol=1e-10)
    return fit.threshold + scale * float(q)


def _delta_se(fit: POTFit, log_pc: float) -> float:
    """Delta-method standard error of the block-maximum quantile (a step size for the walk).

    With ``x_c - u = sigma E``, ``E = expm1(xi g) / xi`` and ``g = log zeta - log p_c``: the
    derivatives are ``sigma exp(xi g)`` in log zeta, ``E`` in sigma and
    ``sigma (g exp(xi g) - E) / xi`` in xi (``sigma g^2 / 2`` at xi = 0); Var(log zeta_hat) is
    ``(1 - zeta) / N_u``.
    """
    g = math.log(fit.zeta) - log_pc
    xi, sigma = fit.xi, fit.sigma
    e = math.expm1(xi * g) / xi if xi != 0.0 else g
    if abs(xi * g) < 1e-4:
        d_xi = sigma * (g * g / 2.0 + xi * g**3 / 3.0)
    else:
        d_xi = sigma * (g * math.exp(xi * g) - e) / xi
    d_log_zeta = sigma * math.exp(xi * g)
    d = np.array([e, d_xi])
    var = d_log_zeta**2 * (1.0 - fit.zeta) / max(fit.exceedances, 1) + float(d @ fit.cov @ d)
    return math.sqrt(var) if math.isfinite(var) and var > 0 else math.nan
