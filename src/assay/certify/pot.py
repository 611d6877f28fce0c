"""Peaks over threshold: a generalized Pareto (GPD) tail fitted to the largest runs of each block.

The block-maximum certificate (`assay.certify.gev`) keeps one run per block. When the sampler
also keeps each block's ``k`` largest runs (``top``, shape ``(blocks, k)``, rows in descending
order), every run above ``u_min = max_b top[b, -1]`` is observed exactly (when ``k`` equals the
block size, every run is), and a threshold model can use all of them. For a threshold
``u >= u_min`` and a run X::

    P(X > x) = zeta * S(x - u),   S(y) = (1 + xi y / sigma)^(-1/xi),   x > u,

with the exceedance rate ``zeta = P(X > u)`` and the GPD survival S (Coles 2001, ch. 4; Coles'
sign convention, which is also ``scipy.stats.genpareto``'s: ``xi < 0`` is a bounded tail with end
point ``u - sigma / xi``, ``xi = 0`` the exponential limit). The ``content`` quantile x_c of the
maximum of ``block_size`` runs solves ``block_size * log(1 - zeta S(x_c - u)) = log(content)``,
so with ``p_c = 1 - content^(1 / block_size)``::

    x_c = u + sigma ((zeta / p_c)^xi - 1) / xi,

written with ``expm1(xi g) / xi`` (``g = log(zeta / p_c)``), which has no ``0 / 0`` at xi = 0.

`fit_pot` fits (zeta, sigma, xi) by maximum likelihood: the count of exceedances is
Binomial(N, zeta), N = blocks * block_size, and the excesses are GPD; the two factors separate,
so zeta_hat = N_u / N and (sigma, xi) come from the excesses alone. `POTFit.bound` is the
profile-likelihood upper confidence limit of x_c over the joint likelihood (Coles 2001,
sec. 4.3.3 reparametrizes the GPD by its return level the same way; here zeta is profiled too).

Sampling for tests and studies: `top_order_statistics` draws the exact top ``k`` of each block
of iid runs from a parent's upper-tail quantile function, by the Rényi representation of
uniform order statistics.

All numerics run in float64 inside ``jax.enable_x64(True)``; the likelihoods are compiled once
per padded size bucket (powers of two) and optimized by SciPy's L-BFGS-B, as in `gev`.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize
import scipy.stats
from jaxtyping import Array, ArrayLike, Float

from assay._types import Key
from assay.certify.gev_distribution import _compiled, _expm1_over, _log1p_over
from assay.certify.gev_likelihood import _PENALTY, _padded, _scipy_fun, _sum_ll

__all__ = [
    "POTBound",
    "POTFit",
    "StabilityTable",
    "fit_pot",
    "gpd_logpdf",
    "gpd_survival",
    "top_order_statistics",
]

logger = logging.getLogger(__name__)

_XI_BOUNDS = (-1.0, 2.0)
"""Shape range searched: below -1 the GPD likelihood is unbounded (the end point at the data's
maximum), above 2 the tail has no mean and no run metric behaves so."""

_MIN_EXCEEDANCES = 30
"""Fewest exceedances a fit accepts: a two-parameter tail fit on fewer is mostly noise."""

_GRID_TOP = 50
"""Exceedances above the highest candidate threshold of the automatic choice."""

_GRID_SIZE = 20
"""Candidate thresholds of the automatic choice (geometrically spaced in the count N_u)."""

_LOWEST_EXPONENT = 2.0 / 3.0
"""The lowest candidate leaves at most ``N^(2/3)`` runs above it (and at least ``_GRID_TOP``):
the order of the mean-squared-error optimal number of upper order statistics for tail
estimators when the second-order parameter is rho = -1 (Hall & Welsh 1985). Lower thresholds
bias slowly converging tails: for normal runs in blocks of 100 (200 blocks) the lowest
threshold the kept runs allow (about 1,500 exceedances) gave 90% coverage of the 97% bound
and 670 exceedances 94% (600 repetitions each), at a cost of 3% in the bound for exactly GPD
tails."""

_BOUND_METHOD = (
    "profile likelihood of the block-maximum quantile over the joint binomial x GPD "
    "likelihood of (zeta, sigma, xi); one-sided upper limit, chi-square(1) cut at "
    "2 * confidence - 1"
)

_RULE = (
    "lowest candidate threshold whose shape estimate lies inside the Wald interval of the shape "
    "at every higher regular candidate, each interval at level 1 - (1 - confidence) / (m - 1) "
    "for m regular candidates (Bonferroni: z = {z:.3g} here), so that a tail that is GPD above "
    "the lowest candidate moves the choice with probability at most 1 - confidence; the "
    "estimates above a valid threshold agree up to sampling variability (Coles 2001, "
    "sec. 4.3.1, parameter-stability plots)"
)


# --------------------------------------------------------------------------------------------
# GPD density, survival and the block-maximum quantile
# --------------------------------------------------------------------------------------------


def gpd_logpdf(y: ArrayLike, sigma: ArrayLike, xi: ArrayLike) -> Float[Array, "..."]:
    """Log density of the generalized Pareto distribution GPD(sigma, xi) of excesses y >= 0.

    ``-log(sigma) - (1 + 1/xi) log(1 + xi y / sigma)``, with the exponential limit
    ``-log(sigma) - y / sigma`` at ``xi = 0`` reached without ``0 / 0``. ``-inf`` outside the
    support (y < 0, or beyond the end point ``-sigma / xi`` when ``xi < 0``); on the end point
    itself the density is ``1 / sigma`` for ``xi = -1`` and infinite for ``xi < -1``.
    Same parametrization as ``scipy.stats.genpareto(c=xi, scale=sigma)``.

    Args:
        y: excesses over the threshold.
        sigma: scale, positive.
        xi: shape; ``xi < 0`` has a bounded tail.

    Returns:
        The log density, broadcast over the arguments.

    Example:
        >>> float(gpd_logpdf(1.0, 1.0, 0.0))  # exponential: log(exp(-1))
        -1.0
    """
    y, sigma, xi = (jnp.asarray(a, dtype=float) for a in (y, sigma, xi))
    z = y / sigma
    log_t_over_xi, inside = _log1p_over(z, xi)
    inside = inside & (z >= 0.0)
    log_t_over_xi = jnp.where(inside, log_t_over_xi, 0.0)
    inner = -jnp.log(sigma) - (1.0 + xi) * log_t_over_xi
    on_edge = (xi * z == -1.0) & (xi <= -1.0)
    edge = jnp.where(xi == -1.0, -jnp.log(sigma), jnp.inf)
    return jnp.where(inside, inner, jnp.where(on_edge, edge, -jnp.inf))


def gpd_survival(y: ArrayLike, sigma: ArrayLike, xi: ArrayLike) -> Float[Array, "..."]:
    """Survival function ``P(Y > y) = (1 + xi y / sigma)^(-1/xi)`` of GPD(sigma, xi).

    1 for ``y <= 0``, 0 at and beyond a bounded tail's end point, ``exp(-y / sigma)`` at
    ``xi = 0``.

    Args:
        y: excesses over the threshold.
        sigma: scale, positive.
        xi: shape.

    Returns:
        The survival probability, broadcast over the arguments.

    Example:
        >>> float(gpd_survival(3.0, 1.0, 1.0))  # (1 + 3)^(-1)
        0.25
    """
    y, sigma, xi = (jnp.asarray(a, dtype=float) for a in (y, sigma, xi))
    z = jnp.maximum(y / sigma, 0.0)
    log_t_over_xi, inside = _log1p_over(z, xi)
    return jnp.where(inside, jnp.exp(-jnp.where(inside, log_t_over_xi, 0.0)), 0.0)


def _block_quantile_excess(g: Array, sigma: Array, xi: Array) -> Array:
    """Excess ``x_c - u = sigma expm1(xi g) / xi`` of the quantile, ``g = log(zeta / p_c)``."""
    return sigma * _expm1_over(g, xi)


def _log_tail_probability(content: float, block_size: int) -> float:
    """``log p_c`` with ``p_c = 1 - content^(1/block_size)``, exact for large block sizes."""
    return math.log(-math.expm1(math.log(content) / block_size))


# --------------------------------------------------------------------------------------------
# Likelihoods (excesses standardized by their mean: z = (x - u) / scale)
# --------------------------------------------------------------------------------------------


_BUCKET = 64
"""Excesses are padded (`gev_likelihood._padded`) to buckets of at least this many values; a
stability table pads every candidate to its largest one's bucket, so one compiled likelihood
serves the whole table."""


def _gpd_nll(theta: Array, zw: Array) -> Array:
    """GPD negative log-likelihood in (log sigma, xi) of padded standardized excesses."""
    return -_sum_ll(gpd_logpdf(zw[0], jnp.exp(theta[0]), theta[1]), zw)


def _gpd_nll_natural(params: Array, zw: Array) -> Array:
    """GPD negative log-likelihood in (sigma, xi)."""
    return -_sum_ll(gpd_logpdf(zw[0], params[0], params[1]), zw)


def _profile_nll(phi: Array, qz: Array, aux: Array, zw: Array) -> Array:
    """Joint nll with the block-maximum quantile fixed at standardized excess ``qz``.

    ``phi = (w, xi)`` with ``zeta = zeta_hat exp(w)``; the scale follows from the quantile,
    ``sigma = qz xi / expm1(xi log(zeta / p_c))``. ``aux = (log zeta_hat, log p_c, N_u, N - N_u)``.
    The binomial part is the deviance from zeta_hat (0 at w = 0), so the value is comparable
    with the GPD nll at the estimate.
    """
    w, xi = phi[0], phi[1]
    log_zeta_hat, log_pc, n_u, n_rest = aux[0], aux[1], aux[2], aux[3]
    log_zeta = log_zeta_hat + w
    sigma = qz / _expm1_over(log_zeta - log_pc, xi)
    # log(1 - zeta); the clamp keeps 0 * inf out when every run exceeds (n_rest = 0).
    rest = jnp.log1p(-jnp.exp(jnp.minimum(log_zeta, -1e-15)))
    rest_hat = jnp.log1p(-jnp.exp(jnp.minimum(log_zeta_hat, -1e-15)))
    binomial = -n_u * w + n_rest * (rest_hat - rest)
    return binomial - _sum_ll(gpd_logpdf(zw[0], sigma, xi), zw)


_gpd_vg = jax.jit(jax.value_and_grad(_gpd_nll))
_gpd_hess = jax.jit(jax.hessian(_gpd_nll_natural))
_gpd_nll_jit = jax.jit(_gpd_nll_natural)
_profile_vg = jax.jit(jax.value_and_grad(_profile_nll))


_LBFGSB_OPTIONS = {"maxiter": 300, "ftol": 1e-13, "gtol": 1e-8}
"""Tolerances of the fits: nll values near 1e3 are resolved to about 1e-10, far finer than the
0.1-2 nll units that intervals and bounds depend on (gev's 1e-15 / 1e-10 took twice the steps)."""


def _minimize(
    vg: Any,
    starts: list[np.ndarray],
    bounds: list[Any],
    *args: Any,
    first: bool = False,
    stop: Callable[[Any], bool] | None = None,
) -> Any:
    """L-BFGS-B from each feasible start; the best finite result, or None.

    With ``first``, stop at the first start that converges (warm starts); ``stop(result)``
    ends the search early too (a GPD fit that runs into the shape's lower limit).
    """
    best = None
    for x0 in starts:
        fun = _scipy_fun(vg, *args)
        if fun(x0)[0] >= _PENALTY:
            continue
        res = scipy.optimize.minimize(
            fun, x0, jac=True, method="L-BFGS-B", bounds=bounds, options=_LBFGSB_OPTIONS
        )
        if not (math.isfinite(res.fun) and res.fun < fun.best[0] + 1e-12):
            res = scipy.optimize.OptimizeResult(
                x=fun.best[1], fun=fun.best[0], success=False, message="best feasible point"
            )
        if best is None or res.fun < best.fun:
            best = res
        if (first and res.success) or (stop is not None and stop(res)):
            break
    return best


def _np(fn: Any, *args: Any) -> np.ndarray:
    with jax.enable_x64(True):
        return np.asarray(_compiled(fn)(*(jnp.asarray(a, dtype=jnp.float64) for a in args)))


# --------------------------------------------------------------------------------------------
# One GPD fit
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _GPD:
    """Maximum-likelihood GPD of one excess sample, in data units."""

    sigma: float
    xi: float
    cov: np.ndarray  # (sigma, xi)
    nll: float
    regular: bool
    warnings: tuple[str, ...]
    converged: bool
    max_abs_grad: float


def _starts(z: np.ndarray) -> list[np.ndarray]:
    """Feasible (log sigma, xi) starts for standardized excesses (mean 1).

    The exponential fit, the method of moments (mean sigma / (1 - xi), variance
    sigma^2 / ((1 - xi)^2 (1 - 2 xi))), two bounded and one heavy tail; a bounded start's scale
    is raised where needed to put the largest excess inside the support.
    """
    zmax = float(np.max(z))
    var = float(np.var(z))
    xis = [0.0, -0.5, -0.9, 0.3]
    if var > 0.0:
        xis.insert(1, float(np.clip(0.5 * (1.0 - 1.0 / var), -0.9, 0.45)))
    starts = []
    for xi in xis:
        sigma = 1.0 - xi  # the mean excess is 1
        if xi < 0.0:
            sigma = max(sigma, -xi * zmax * 1.001)
        starts.append(np.array([math.log(sigma), xi]))
    return starts


def _fit_gpd(excess: np.ndarray, warm: np.ndarray | None = None, size: int = 0) -> _GPD:
    """GPD maximum likelihood of excesses (> 0) with Hessian standard errors.

    ``warm``: a (sigma, xi) guess in data units tried first; with it the first start that
    converges is kept (the stability table's neighbouring thresholds), else the best of all.
    ``size``: pad to at least this many values (see `gev_likelihood._padded`).
    """
    scale = float(np.mean(excess))
    z = excess / scale
    zw = _padded(z, size, _BUCKET)
    starts = _starts(z)
    if warm is not None and math.isfinite(warm[0]) and warm[0] > 0 and math.isfinite(warm[1]):
        xi_w = float(np.clip(warm[1], _XI_BOUNDS[0] + 1e-3, _XI_BOUNDS[1] - 1e-3))
        sig_w = warm[0] / scale
        if xi_w < 0:
            sig_w = max(sig_w, -xi_w * float(np.max(z)) * 1.001)
        starts.insert(0, np.array([math.log(sig_w), xi_w]))
    res = _minimize(
        _gpd_vg,
        starts,
        [(None, None), _XI_BOUNDS],
        zw,
        first=warm is not None,
        # At the lower limit the likelihood rises towards a tail ending at the largest excess;
        # every start ends there (slowly, along the support's edge): one is enough.
        stop=lambda r: bool(r.x[1] <= _XI_BOUNDS[0] + 1e-6),
    )
    if res is None:
        raise ValueError("GPD maximum likelihood failed from every starting value")
    sigma_z, xi = math.exp(float(res.x[0])), float(res.x[1])
    params = jnp.asarray([sigma_z, xi])
    hess = np.asarray(_gpd_hess(params, zw))
    nll_z = float(_gpd_nll_jit(params, zw))
    grad = np.asarray(_gpd_vg(jnp.asarray(res.x), zw)[1])
    warnings: list[str] = []
    regular = True
    if xi <= _XI_BOUNDS[0] + 1e-6 or xi >= _XI_BOUNDS[1] - 1e-6:
        regular = False
        why = (
            "the likelihood grows towards a tail ending at the largest run (an atom or a "
            "lighter-than-uniform end)"
            if xi < 0
            else "a tail heavier than any run metric should have"
        )
        warnings.append(
            f"The shape estimate xi = {xi:.3g} sits on the search limit {_XI_BOUNDS}: {why}. "
            "Not a regular maximum; standard errors and likelihood intervals are unreliable."
        )
    ok = bool(np.all(np.isfinite(hess))) and bool(np.all(np.linalg.eigvalsh(hess) > 0.0))
    if ok:
        cov_z = np.linalg.inv(hess)
    else:
        regular = False
        cov_z = np.full((2, 2), np.nan)
        warnings.append(
            "The observed information of (sigma, xi) is not positive definite at the estimate; "
            "standard errors are not available."
        )
    if regular and xi < -0.5:
        warnings.append(
            f"xi = {xi:.3g} < -0.5: maximum likelihood is not regular there (Smith 1985), so "
            "standard errors and likelihood intervals are approximate at best."
        )
    jac = np.diag([scale, 1.0])
    return _GPD(
        sigma=scale * sigma_z,
        xi=xi,
        cov=jac @ cov_z @ jac,
        nll=nll_z + excess.size * math.log(scale),
        regular=regular,
        warnings=tuple(warnings),
        converged=bool(res.success),
        max_abs_grad=float(np.max(np.abs(grad))),
    )


# --------------------------------------------------------------------------------------------
# Threshold stability
# --------------------------------------------------------------------------------------------


def _float_list(a: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(a, dtype=np.float64)]


@dataclass(frozen=True, eq=False)
class StabilityTable:
    """GPD fits over candidate thresholds: the data of a parameter-stability plot.

    Row j is the fit to the exceedances of ``threshold[j]`` (ascending). The modified scale
    ``sigma* = sigma - xi u`` does not depend on the threshold when the GPD holds, nor does
    ``xi``; intervals are two-sided Wald intervals at ``confidence`` (delta method for sigma*),
    NaN where the fit is not regular.

    Attributes:
        threshold: candidate thresholds u, ascending.
        exceedances: N_u, runs above each (strictly).
        xi: shape estimates.
        se_xi: their standard errors.
        xi_low: lower interval limits of xi.
        xi_high: upper interval limits of xi.
        sigma_star: modified scale estimates.
        se_sigma_star: their standard errors.
        sigma_star_low: lower interval limits of sigma*.
        sigma_star_high: upper interval limits of sigma*.
        regular: whether each fit was regular (see `POTFit.regular`).
        confidence: level of the intervals.
        chosen: index of the threshold `fit_pot` chose, None when the user gave one.
        rule: the selection rule, in words.
    """

    threshold: np.ndarray
    exceedances: np.ndarray
    xi: np.ndarray
    se_xi: np.ndarray
    xi_low: np.ndarray
    xi_high: np.ndarray
    sigma_star: np.ndarray
    se_sigma_star: np.ndarray
    sigma_star_low: np.ndarray
    sigma_star_high: np.ndarray
    regular: np.ndarray
    confidence: float
    chosen: int | None
    rule: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN as Python's json writes it)."""
        out: dict[str, Any] = {}
        for name in (
            "threshold",
            "xi",
            "se_xi",
            "xi_low",
            "xi_high",
            "sigma_star",
            "se_sigma_star",
            "sigma_star_low",
            "sigma_star_high",
        ):
            out[name] = _float_list(getattr(self, name))
        out["exceedances"] = [int(v) for v in self.exceedances]
        out["regular"] = [bool(v) for v in self.regular]
        out["confidence"] = self.confidence
        out["chosen"] = self.chosen
        out["rule"] = self.rule
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StabilityTable:
        """Inverse of `to_dict`."""
        floats = {
            name: np.asarray(d[name], dtype=np.float64)
            for name in (
                "threshold",
                "xi",
                "se_xi",
                "xi_low",
                "xi_high",
                "sigma_star",
                "se_sigma_star",
                "sigma_star_low",
                "sigma_star_high",
            )
        }
        return cls(
            **floats,
            exceedances=np.asarray(d["exceedances"], dtype=np.int64),
            regular=np.asarray(d["regular"], dtype=bool),
            confidence=float(d["confidence"]),
            chosen=None if d["chosen"] is None else int(d["chosen"]),
            rule=str(d["rule"]),
        )


def _candidates(pooled: np.ndarray, u_min: float, n_total: int) -> list[tuple[float, int]]:
    """Candidate (u, N_u), ascending in u; ``pooled`` is sorted descending."""
    usable = int(np.sum(pooled >= u_min))  # values that may serve as a threshold
    m_max = min(usable - 1, max(_GRID_TOP, int(n_total**_LOWEST_EXPONENT)))
    m_min = min(_GRID_TOP, m_max)
    if m_max < _MIN_EXCEEDANCES:
        return []
    counts = np.unique(np.round(np.geomspace(m_min, m_max, _GRID_SIZE)).astype(np.int64))
    out: dict[float, int] = {}
    for m in counts:
        u = float(pooled[m])
        n_u = int(np.sum(pooled > u))
        if n_u >= _MIN_EXCEEDANCES:
            out[u] = n_u
    return sorted(out.items())


def _wald(est: float, se: float, z: float) -> tuple[float, float]:
    if not math.isfinite(se):
        return math.nan, math.nan
    return est - z * se, est + z * se


def _stability(
    pooled: np.ndarray, cands: list[tuple[float, int]], confidence: float
) -> tuple[StabilityTable, list[_GPD | None]]:
    """Fit every candidate, from the highest down (each warm-started from the one above)."""
    z = float(scipy.stats.norm.ppf(0.5 + confidence / 2.0))
    fits: list[_GPD | None] = [None] * len(cands)
    size = max((c[1] for c in cands), default=0)
    warm: np.ndarray | None = None
    for j in range(len(cands) - 1, -1, -1):
        u, n_u = cands[j]
        excess = pooled[:n_u] - u
        if np.ptp(excess) == 0.0:
            continue
        try:
            fit = _fit_gpd(excess, warm, size)
        except ValueError:
            continue
        fits[j] = fit
        sigma_star = fit.sigma - fit.xi * u
        if j > 0:
            next_u = cands[j - 1][0]
            warm = np.array([sigma_star + fit.xi * next_u, fit.xi])
    rows: dict[str, list[float]] = {
        k: []
        for k in (
            "xi",
            "se_xi",
            "xi_low",
            "xi_high",
            "sigma_star",
            "se_sigma_star",
            "sigma_star_low",
            "sigma_star_high",
        )
    }
    regular = []
    for (u, _), cand in zip(cands, fits, strict=True):
        if cand is None:
            for v in rows.values():
                v.append(math.nan)
            regular.append(False)
            continue
        se_xi = math.sqrt(cand.cov[1, 1]) if cand.regular else math.nan
        ss = cand.sigma - cand.xi * u
        var_ss = cand.cov[0, 0] - 2.0 * u * cand.cov[0, 1] + u * u * cand.cov[1, 1]
        se_ss = math.sqrt(var_ss) if cand.regular and var_ss >= 0 else math.nan
        xi_lo, xi_hi = _wald(cand.xi, se_xi, z)
        ss_lo, ss_hi = _wald(ss, se_ss, z)
        for name, val in (
            ("xi", cand.xi),
            ("se_xi", se_xi),
            ("xi_low", xi_lo),
            ("xi_high", xi_hi),
            ("sigma_star", ss),
            ("se_sigma_star", se_ss),
            ("sigma_star_low", ss_lo),
            ("sigma_star_high", ss_hi),
        ):
            rows[name].append(val)
        regular.append(cand.regular)
    table = StabilityTable(
        threshold=np.array([c[0] for c in cands], dtype=np.float64),
        exceedances=np.array([c[1] for c in cands], dtype=np.int64),
        **{k: np.asarray(v, dtype=np.float64) for k, v in rows.items()},
        regular=np.asarray(regular, dtype=bool),
        confidence=confidence,
        chosen=None,
        rule=_RULE.format(z=math.nan),
    )
    return table, fits


def _choose(table: StabilityTable, fits: list[_GPD | None]) -> tuple[int, list[str], float]:
    """Index chosen by the stability rule (see `_RULE`), warnings, and the rule's z."""
    regular = np.flatnonzero(table.regular)
    z = float(
        scipy.stats.norm.ppf(1.0 - (1.0 - table.confidence) / (2.0 * max(regular.size - 1, 1)))
    )
    if regular.size == 0:
        fitted = [j for j, f in enumerate(fits) if f is not None]
        if not fitted:
            raise ValueError(
                "no candidate threshold could be fitted: the excesses are constant (an atom in "
                "the metric) at every candidate, so the kept runs show no continuous tail"
            )
        return (
            fitted[0],
            ["No candidate threshold gave a regular GPD fit; the lowest one fitted was used."],
            z,
        )
    for j in regular:
        higher = regular[regular > j]
        if bool(np.all(np.abs(table.xi[higher] - table.xi[j]) <= z * table.se_xi[higher])):
            if j == regular[-1] and regular.size > 1:
                return (
                    int(j),
                    [
                        "No candidate threshold below the highest has a shape estimate consistent "
                        "with all the estimates above it; the highest candidate was used. The tail "
                        "may not be GPD-like in the observed range."
                    ],
                    z,
                )
            return int(j), [], z
    return int(regular[-1]), [], z  # not reached: the highest regular candidate qualifies


# --------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class POTBound:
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

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        d = dict(self.__dict__)
        d["warnings"] = list(self.warnings)
        return d


@dataclass(frozen=True, eq=False)
class POTFit:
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
    cov: np.ndarray
    nll: float
    regular: bool
    warnings: tuple[str, ...]
    stability: StabilityTable
    excesses: np.ndarray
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
        if estimate is None:
            reason = (
                f"the {content:g} quantile of the maximum of {self.block_size} runs has "
                f"exceedance probability {math.exp(log_pc):.3g} per run, above the threshold's "
                f"rate zeta = {self.zeta:.3g}: it lies below the threshold u = "
                f"{self.threshold:.6g}, where the tail model does not reach; use the "
                "block-maximum (GEV) bound"
            )
            return POTBound(
                value=None,
                estimate=None,
                content=content,
                confidence=confidence,
                block_size=self.block_size,
                method=_BOUND_METHOD,
                regular=self.regular,
                reason=reason,
                warnings=self.warnings,
            )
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
            warnings=self.warnings,
        )

    # ---- serialisation ----
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``json.dumps`` works; inf/NaN use Python's JSON extensions)."""
        d: dict[str, Any] = {}
        for name in (
            "threshold",
            "threshold_choice",
            "u_min",
            "exceedances",
            "n",
            "blocks",
            "block_size",
            "kept",
            "zeta",
            "se_zeta",
            "sigma",
            "se_sigma",
            "xi",
            "se_xi",
            "nll",
            "regular",
        ):
            d[name] = getattr(self, name)
        d["cov"] = self.cov.tolist()
        d["warnings"] = list(self.warnings)
        d["stability"] = self.stability.to_dict()
        d["excesses"] = _float_list(self.excesses)
        d["diagnostics"] = dict(self.diagnostics)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> POTFit:
        """Inverse of `to_dict`."""
        return cls(
            threshold=float(d["threshold"]),
            threshold_choice=str(d["threshold_choice"]),
            u_min=float(d["u_min"]),
            exceedances=int(d["exceedances"]),
            n=int(d["n"]),
            blocks=int(d["blocks"]),
            block_size=int(d["block_size"]),
            kept=int(d["kept"]),
            zeta=float(d["zeta"]),
            se_zeta=float(d["se_zeta"]),
            sigma=float(d["sigma"]),
            se_sigma=float(d["se_sigma"]),
            xi=float(d["xi"]),
            se_xi=float(d["se_xi"]),
            cov=np.asarray(d["cov"], dtype=np.float64),
            nll=float(d["nll"]),
            regular=bool(d["regular"]),
            warnings=tuple(d.get("warnings", ())),
            stability=StabilityTable.from_dict(d["stability"]),
            excesses=np.asarray(d["excesses"], dtype=np.float64),
            diagnostics=dict(d.get("diagnostics", {})),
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
        res = _minimize(_profile_vg, starts, bounds, jnp.asarray(q), aux, zw, first=True)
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


# --------------------------------------------------------------------------------------------
# Fitting
# --------------------------------------------------------------------------------------------


def _validate_top(top: Any, block_size: Any) -> np.ndarray:
    arr = np.asarray(top)
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(
            "top must be a 2-D array (blocks, k) of each block's k largest runs, got an array "
            f"of shape {arr.shape}"
        )
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"top must be numeric, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if isinstance(block_size, bool) or not isinstance(block_size, int | np.integer):
        raise ValueError(f"block_size must be an integer, got {block_size!r}")
    if block_size < arr.shape[1]:
        raise ValueError(
            f"block_size = {block_size} is smaller than the {arr.shape[1]} runs kept per block "
            "(top's second axis); give the number of runs each block simulated"
        )
    bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
    if bad.size:
        shown = ", ".join(str(b) for b in bad[:10]) + (", ..." if bad.size > 10 else "")
        raise ValueError(
            f"top must be finite; {bad.size} blocks hold NaN or inf values (blocks {shown}): "
            "failed simulations or a metric that is not finite; fix or drop those blocks"
        )
    unsorted = np.flatnonzero(np.any(np.diff(arr, axis=1) > 0.0, axis=1))
    if unsorted.size:
        shown = ", ".join(str(b) for b in unsorted[:10]) + (", ..." if unsorted.size > 10 else "")
        raise ValueError(
            f"each row of top must be in descending order (largest run first); {unsorted.size} "
            f"blocks are not (blocks {shown})"
        )
    return arr


def fit_pot(
    top: ArrayLike,
    *,
    block_size: int,
    threshold: float | None = None,
    confidence: float = 0.97,
) -> POTFit:
    """Fit a peaks-over-threshold model (binomial rate, GPD excesses) to blocks' largest runs.

    The exceedances of the threshold u are the kept runs strictly above u; every run above
    ``u_min = max_b top[b, -1]`` was kept, so any ``u >= u_min`` sees all of its exceedances
    (every threshold does when ``k == block_size``). zeta_hat = N_u / N exactly; (sigma, xi) by
    maximum likelihood (L-BFGS-B on (log sigma, xi) of the excesses scaled by their mean, shape
    searched in [-1, 2], several starts), with standard errors from the inverse observed
    information.

    With ``threshold=None`` the threshold is chosen from up to 20 candidates: order statistics
    of the pooled kept runs with N_u geometrically spaced from about 50 exceedances down to the
    lowest threshold allowed (``u_min``, and no lower than leaving ``N^(2/3)`` runs above it,
    the order of the error-optimal count for tails with second-order parameter -1; Hall &
    Welsh 1985). Each candidate is fitted, and the lowest whose shape estimate lies inside the
    Wald interval of the shape at every higher regular candidate is chosen, with the intervals
    at the family-wise level ``confidence`` (Bonferroni over the m - 1 comparisons): a formal
    reading of the parameter-stability plot (Coles 2001, sec. 4.3.1), in which the estimates
    above a valid threshold agree up to sampling variability. The table of all candidates
    (u, N_u, xi, sigma* = sigma - xi u, and their intervals at ``confidence``) is kept in the
    result, with the rule in words.

    Args:
        top: ``(blocks, k)`` array of each block's k largest runs, rows in descending order
            (values may repeat), all finite.
        block_size: runs simulated per block (>= k).
        threshold: the threshold u, at least ``u_min``; None chooses it (see above).
        confidence: level of the stability table's intervals and family-wise level of the
            selection rule, in (0, 1).

    Returns:
        A `POTFit`.

    Raises:
        ValueError: a malformed ``top`` (naming the blocks with non-finite values or out of
            order), a threshold below ``u_min``, fewer than 30 exceedances, or constant excesses.

    Example:
        >>> top = top_order_statistics(jax.random.key(0), blocks=200, block_size=1000, k=16,
        ...                            tail_quantile=lambda s: 1.0 - s ** (1 / 3))
        >>> fit = fit_pot(top, block_size=1000)
        >>> bool(fit.xi < 0 and fit.endpoint > top.max())
        True
    """
    arr = _validate_top(top, block_size)
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    blocks, kept = arr.shape
    n_total = blocks * int(block_size)
    u_min = float(np.max(arr[:, -1])) if block_size > kept else -math.inf
    pooled = np.sort(arr.ravel())[::-1]
    if threshold is not None:
        threshold = float(threshold)
        if not math.isfinite(threshold):
            raise ValueError(f"threshold must be finite, got {threshold!r}")
        if threshold < u_min:
            raise ValueError(
                f"threshold = {threshold!r} is below u_min = {u_min!r}, the largest of the "
                f"blocks' {kept}-th largest runs: below it some exceedances were not kept. Give "
                "a threshold >= u_min, or keep more runs per block"
            )
        n_u = int(np.sum(pooled > threshold))
        if n_u < _MIN_EXCEEDANCES:
            raise ValueError(
                f"threshold = {threshold!r} has {n_u} exceedances; at least {_MIN_EXCEEDANCES} "
                f"are needed: lower the threshold (>= u_min = {u_min!r}) or simulate more blocks"
            )
    cands = _candidates(pooled, u_min, n_total)
    if threshold is None and not cands:
        usable = int(np.sum(pooled > u_min))
        raise ValueError(
            f"too few exceedances: {usable} runs lie above u_min = {u_min!r} and at least "
            f"{_MIN_EXCEEDANCES + 1} are needed to choose a threshold; simulate more blocks or "
            "keep more runs per block"
        )
    with jax.enable_x64(True):
        table, fits = _stability(pooled, cands, confidence)
        warnings: list[str] = []
        gpd: _GPD | None = None
        if threshold is None:
            chosen, rule_warnings, z = _choose(table, fits)
            warnings.extend(rule_warnings)
            u, n_u = cands[chosen]
            gpd = fits[chosen]
            table = dataclasses.replace(table, chosen=chosen, rule=_RULE.format(z=z))
            choice = "automatic"
        else:
            u, choice = threshold, "given"
        excess = pooled[:n_u] - u
        if np.ptp(excess) == 0.0:
            raise ValueError(
                f"the {n_u} excesses over u = {u!r} are all equal ({excess[0]!r}): the metric "
                "has an atom there and no continuous tail; a GPD cannot be fitted"
            )
        if gpd is None:
            gpd = _fit_gpd(excess, size=int(np.max(table.exceedances, initial=0)))
    zeta = n_u / n_total
    warnings = [*gpd.warnings, *warnings]
    if not gpd.converged:
        logger.info("L-BFGS-B did not report convergence; best point of all starts kept")
    binomial_ll = n_u * math.log(zeta)
    if n_u < n_total:
        binomial_ll += (n_total - n_u) * math.log1p(-zeta)
    return POTFit(
        threshold=float(u),
        threshold_choice=choice,
        u_min=u_min,
        exceedances=int(n_u),
        n=n_total,
        blocks=blocks,
        block_size=int(block_size),
        kept=kept,
        zeta=zeta,
        se_zeta=math.sqrt(zeta * (1.0 - zeta) / n_total),
        sigma=gpd.sigma,
        se_sigma=math.sqrt(gpd.cov[0, 0]) if gpd.regular else math.nan,
        xi=gpd.xi,
        se_xi=math.sqrt(gpd.cov[1, 1]) if gpd.regular else math.nan,
        cov=gpd.cov,
        nll=gpd.nll - binomial_ll,
        regular=gpd.regular,
        warnings=tuple(warnings),
        stability=table,
        excesses=excess,
        diagnostics={"converged": gpd.converged, "max_abs_grad_standardized": gpd.max_abs_grad},
    )


# --------------------------------------------------------------------------------------------
# Exact top order statistics
# --------------------------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("blocks", "k"))
def _top_log_cdf(key: Key, n: Array, *, blocks: int, k: int) -> Array:
    """``log U_(n), log U_(n-1), ...`` (the k largest of n uniforms) for each block."""

    def one(b: Array) -> Array:
        e = jax.random.exponential(jax.random.fold_in(key, b), (k,), dtype=jnp.float64)
        return -jnp.cumsum(e / (n - jnp.arange(k, dtype=jnp.float64)))

    return jax.vmap(one)(jnp.arange(blocks))


def top_order_statistics(
    key: Key,
    *,
    blocks: int,
    block_size: int,
    k: int,
    tail_quantile: Callable[[np.ndarray], ArrayLike],
) -> Float[np.ndarray, "blocks k"]:
    """Exact draws of the k largest of ``block_size`` iid runs in each of ``blocks`` blocks.

    The top of n uniforms is ``U_(n) = V_1^(1/n)``, ``U_(n-1) = U_(n) V_2^(1/(n-1))``, ... with
    iid uniform V (Rényi's representation), so ``log U_(n-j) = -sum_{i<=j} E_i / (n - i)`` with
    standard exponentials E; the runs are ``tail_quantile(1 - U)``, with ``1 - U`` computed as
    ``-expm1(log U)`` so that the survival probabilities stay exact for large blocks. Block b
    draws from ``fold_in(key, b)``, so a block's runs do not depend on how many blocks are drawn.

    Args:
        key: JAX random key.
        blocks: number of blocks.
        block_size: runs per block, n.
        k: runs kept per block, 1 <= k <= n.
        tail_quantile: ``s -> F^{-1}(1 - s)``, the parent's upper-tail quantile, vectorized over
            a NumPy float64 array of survival probabilities s in (0, 1] (NumPy, SciPy or JAX
            functions all work).

    Returns:
        A float64 ``(blocks, k)`` array, each row in descending order.

    Raises:
        ValueError: bad sizes, or a ``tail_quantile`` that returns the wrong shape.

    Example:
        >>> top = top_order_statistics(jax.random.key(0), blocks=3, block_size=1000, k=4,
        ...                            tail_quantile=lambda s: -np.log(s))
        >>> top.shape, bool(np.all(np.diff(top, axis=1) <= 0))
        ((3, 4), True)
    """
    for name, val in (("blocks", blocks), ("block_size", block_size), ("k", k)):
        if isinstance(val, bool) or not isinstance(val, int | np.integer) or val < 1:
            raise ValueError(f"{name} must be a positive integer, got {val!r}")
    if k > block_size:
        raise ValueError(f"k = {k} exceeds block_size = {block_size}: a block has only n runs")
    with jax.enable_x64(True):
        log_cdf = _top_log_cdf(key, jnp.asarray(float(block_size)), blocks=int(blocks), k=int(k))
        survival = np.asarray(-jnp.expm1(log_cdf), dtype=np.float64)
    values = np.asarray(tail_quantile(survival), dtype=np.float64)
    if values.shape != survival.shape:
        raise ValueError(
            f"tail_quantile returned shape {values.shape} for survival probabilities of shape "
            f"{survival.shape}; it must be vectorized elementwise"
        )
    return values
