"""The generalized Pareto distribution (GPD) of excesses and its maximum-likelihood fit.

`gpd_logpdf` and `gpd_survival` in Coles' (2001, ch. 4) parametrization, also
``scipy.stats.genpareto``'s (``xi < 0`` a bounded tail, ``xi = 0`` the exponential limit); the
excess of the block-maximum quantile; the likelihoods `assay.certify.pot` maximizes (the GPD
alone, and the joint binomial x GPD likelihood with the quantile fixed, for the profile bound),
compiled once per padded size bucket; and `_fit_gpd`, the fit of one excess sample by SciPy's
L-BFGS-B from several starts, with standard errors from the observed information.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from assay.certify.gev_distribution import _compiled, _expm1_over, _log1p_over
from assay.certify.gev_likelihood import _minimize, _padded, _sum_ll

__all__ = ["gpd_logpdf", "gpd_survival"]

_XI_BOUNDS = (-1.0, 2.0)
"""Shape range searched: below -1 the GPD likelihood is unbounded (the end point at the data's
maximum), above 2 the tail has no mean and no run metric behaves so."""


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
        options=_LBFGSB_OPTIONS,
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
