"""GEV maximum likelihood and profile-likelihood bounds for many samples at once.

`fit_gev_batch` fits a GEV to every row of a (B, n) array in one compiled, vmapped call, and
`quantile_upper_limit` finds each row's upper profile-likelihood limit of a quantile of the
block maximum. They are what the calibrated bound (`assay.certify.rules`), the coverage battery
and the diagnostics' bootstrap bands run on: a parametric bootstrap or a coverage study fits
thousands of samples, and SciPy's L-BFGS-B one sample at a time (`fit_gev`) would take hours
where this takes seconds (the measured figures are in docs/performance.md).

The optimizer is written here rather than taken from a library because it must run under `vmap`
with a fixed cost per row: a Levenberg-Marquardt Newton method on (mu, log sigma, xi) of the
standardized data (three parameters, exact Hessians by JAX), a fixed number of steps, a step
accepted only when the negative log-likelihood decreases, and xi kept in the same search range as
`fit_gev` ([-1, 2]). Its optimum matches `fit_gev`'s to within the optimizers' tolerances (tested).

Rows are padded with zero weights to a power-of-two length (as in `gev_likelihood._padded`), so
each bucket of sample sizes compiles once.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from assay.certify.gev_distribution import _expm1_over, gev_logpdf
from assay.certify.gev_likelihood import _XI_BOUNDS

__all__ = ["BatchFit", "fit_gev_batch", "quantile_upper_limit"]

_MLE_STEPS = 100
_PROFILE_STEPS = 60
_BRACKET_STEPS = 40
_REFINEMENTS = 40
_GRAD_TOL = 1e-5
"""A fit counts as converged when its largest gradient entry (standardized data, summed
log-likelihood) is below this, or it is pinned at a search limit of xi."""
_EDGE = 1e-6


@dataclass(frozen=True)
class BatchFit:
    """GEV maximum-likelihood fits of the rows of a (B, n) array.

    Attributes:
        mu: location of each row's fit.
        sigma: scale.
        xi: shape (Coles' convention).
        nll: negative log-likelihood of each row at its fit.
        regular: whether the fit is a regular interior maximum: converged, xi strictly inside
            the search range (-1, 2) and the observed information positive definite.
        loc: the standardization of each row (mean), kept for the profile limits.
        scale: the standardization of each row (standard deviation).
        theta: (B, 3) standardized estimates (mu, log sigma, xi).
        data: the rows fitted.
        xi_se: the standard error of each row's xi from the observed information (NaN where
            the information is not positive definite).
    """

    mu: Float[np.ndarray, " B"]
    sigma: Float[np.ndarray, " B"]
    xi: Float[np.ndarray, " B"]
    nll: Float[np.ndarray, " B"]
    regular: Bool[np.ndarray, " B"]
    loc: Float[np.ndarray, " B"]
    scale: Float[np.ndarray, " B"]
    theta: Float[np.ndarray, "B 3"]
    data: Float[np.ndarray, "B n"]
    xi_se: Float[np.ndarray, " B"]


_ROWS = 64
"""Rows per compiled call: the batch is run in chunks of this many rows (the last padded), so
each function compiles once per length bucket whatever the number of rows."""


def _by_chunks(function: Any, *arrays: np.ndarray) -> list[np.ndarray]:
    """`function` (vmapped over rows) applied to row-aligned arrays in chunks of `_ROWS`.

    Chunks are dispatched round-robin to the host's devices before any result is read, so
    with two CPU devices two chunks compute at once (JAX dispatches asynchronously).
    """
    rows = arrays[0].shape[0]
    devices = jax.devices()
    pending = []
    for index, first in enumerate(range(0, rows, _ROWS)):
        device = devices[index % len(devices)]
        parts = []
        for array in arrays:
            part = array[first : first + _ROWS]
            if part.shape[0] < _ROWS:
                pad = np.repeat(part[:1], _ROWS - part.shape[0], axis=0)
                part = np.concatenate([part, pad])
            parts.append(jax.device_put(part, device))
        result = function(*parts)
        pending.append(
            (min(_ROWS, rows - first), result if isinstance(result, tuple) else (result,))
        )
    outputs = [[np.asarray(r)[:size] for r in result] for size, result in pending]
    return [np.concatenate([chunk[i] for chunk in outputs]) for i in range(len(outputs[0]))]


def _bucket(n: int) -> int:
    return max(128, 1 << (n - 1).bit_length())


def _pad(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B, n) -> values and weights (B, m), m a power of two; pads repeat the first value."""
    b, n = z.shape
    m = _bucket(n)
    values = np.repeat(z[:, :1], m, axis=1)
    values[:, :n] = z
    weights = np.zeros((b, m))
    weights[:, :n] = 1.0
    return values, weights


def _nll(theta: Array, z: Array, w: Array) -> Array:
    ll = gev_logpdf(z, theta[0], jnp.exp(theta[1]), theta[2])
    return -jnp.sum(jnp.where(w > 0.0, ll, 0.0))


def _lm(f: Any, x0: Array, lower: Array, upper: Array, steps: int) -> tuple[Array, Array]:
    """Levenberg-Marquardt Newton minimization of `f` in a box.

    Stops after `steps` steps or once the projected gradient (components that point out of
    the box at a bound dropped) is below `_GRAD_TOL`; under `vmap` a batch runs until its
    slowest row stops, the others unchanged.
    """
    grad = jax.grad(f)
    hess = jax.hessian(f)
    size = x0.shape[0]

    def projected(x: Array, g: Array) -> Array:
        pinned = ((x <= lower) & (g > 0.0)) | ((x >= upper) & (g < 0.0))
        return jnp.where(pinned, 0.0, g)

    def going(state: tuple[Any, ...]) -> Array:
        k, x, _, lam = state
        small = jnp.max(jnp.abs(projected(x, grad(x)))) < _GRAD_TOL
        return (k < steps) & ~small & (lam < 1e8)

    def step(state: tuple[Any, ...]) -> tuple[Any, ...]:
        k, x, fx, lam = state
        g = grad(x)
        h = hess(x)
        scale = jnp.maximum(jnp.abs(jnp.diag(h)), 1e-8)
        d = jnp.linalg.solve(h + lam * jnp.diag(scale) + 1e-12 * jnp.eye(size), g)
        d = jnp.where(jnp.all(jnp.isfinite(d)), d, g / scale)
        xn = jnp.clip(x - d, lower, upper)
        fn = f(xn)
        ok = jnp.isfinite(fn) & (fn <= fx)
        return (
            k + 1,
            jnp.where(ok, xn, x),
            jnp.where(ok, fn, fx),
            jnp.where(ok, jnp.maximum(lam * 0.1, 1e-10), jnp.minimum(lam * 10.0, 1e12)),
        )

    _, x, fx, _ = jax.lax.while_loop(going, step, (0, x0, f(x0), jnp.asarray(1e-3)))
    return x, fx


def _pwm_start(z: Array, w: Array) -> Array:
    """Hosking's probability-weighted-moment estimates (mu, log sigma, xi) of one padded row."""
    n = jnp.sum(w)
    order = jnp.argsort(jnp.where(w > 0.0, z, jnp.inf))
    x = jnp.where(w[order] > 0.0, z[order], 0.0)
    i = jnp.arange(z.shape[0], dtype=z.dtype)
    b0 = jnp.sum(x) / n
    b1 = jnp.sum(i / (n - 1) * x) / n
    b2 = jnp.sum(i * (i - 1) / ((n - 1) * (n - 2)) * x) / n
    l1, l2, l3 = b0, 2 * b1 - b0, 6 * b2 - 6 * b1 + b0
    c = 2.0 / (3.0 + l3 / l2) - math.log(2.0) / math.log(3.0)
    k = jnp.clip(7.8590 * c + 2.9554 * c**2, -0.9, 0.9)
    k_safe = jnp.where(jnp.abs(k) < 1e-6, 1e-6, k)
    g = jnp.exp(jax.scipy.special.gammaln(1.0 + k_safe))
    sigma = jnp.maximum(l2 * k_safe / ((1.0 - 2.0**-k_safe) * g), 1e-8)
    mu = l1 - sigma * (1.0 - g) / k_safe
    return jnp.stack([mu, jnp.log(sigma), -k])


def _fit_row(z: Array, w: Array) -> tuple[Array, Array, Array, Array]:
    """(theta, nll, regular, standard error of xi) of one padded standardized row."""
    lower = jnp.asarray([-jnp.inf, -jnp.inf, _XI_BOUNDS[0]])
    upper = jnp.asarray([jnp.inf, jnp.inf, _XI_BOUNDS[1]])
    n = jnp.sum(w)
    mean = jnp.sum(w * z) / n
    sd = jnp.sqrt(jnp.sum(w * (z - mean) ** 2) / n)
    sigma0 = math.sqrt(6.0) * sd / math.pi
    gumbel = jnp.stack([mean - np.euler_gamma * sigma0, jnp.log(sigma0), 0.0])
    f = functools.partial(_nll, z=z, w=w)
    pwm = _pwm_start(z, w)
    start = jnp.where(jnp.isfinite(f(pwm)), pwm, gumbel)
    best_x, best_f = _lm(f, start, lower, upper, _MLE_STEPS)
    g = jax.grad(f)(best_x)
    h = jax.hessian(f)(best_x)
    xi = best_x[2]
    interior = (xi > _XI_BOUNDS[0] + _EDGE) & (xi < _XI_BOUNDS[1] - _EDGE)
    converged = jnp.max(jnp.abs(g)) < _GRAD_TOL
    positive = jnp.all(jnp.linalg.eigvalsh(h) > 0.0)
    regular = interior & converged & positive & jnp.isfinite(best_f)
    # xi is scale-free, so its standard error on the standardized data is its standard error.
    xi_variance = jnp.linalg.inv(h)[2, 2]
    xi_se = jnp.where(positive, jnp.sqrt(jnp.abs(xi_variance)), jnp.nan)
    return best_x, best_f, regular, xi_se


@functools.cache
def _fit_rows() -> Any:
    return jax.jit(jax.vmap(_fit_row))


def _standardized(data: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    x = np.asarray(data, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] < 10:
        raise ValueError(f"data must be a (B, n) array with n >= 10 maxima, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        rows = np.flatnonzero(~np.all(np.isfinite(x), axis=1))
        raise ValueError(f"data must be finite; rows {rows[:10].tolist()} hold NaN or inf")
    loc = x.mean(axis=1)
    scale = x.std(axis=1)
    constant = np.flatnonzero(scale == 0.0)
    if constant.size:
        raise ValueError(f"rows {constant[:10].tolist()} are constant; a GEV cannot be fitted")
    return x, loc, scale, (x - loc[:, None]) / scale[:, None]


def fit_gev_batch(data: Any) -> BatchFit:
    """Fit a GEV by maximum likelihood to every row of `data` at once.

    Args:
        data: a (B, n) array, n >= 10, each row one sample of block maxima (finite, not
            constant).

    Returns:
        A `BatchFit` with one fit per row.

    Example:
        >>> from assay.certify.gev_distribution import gev_sample
        >>> x = np.asarray(gev_sample(jax.random.key(0), 1.0, 2.0, 0.1, (3, 500)))
        >>> fits = fit_gev_batch(x)
        >>> bool(np.all(np.abs(fits.xi - 0.1) < 0.15)), bool(fits.regular.all())
        (True, True)
    """
    x, loc, scale, z = _standardized(data)
    values, weights = _pad(z)
    with jax.enable_x64(True):
        theta, nll_z, regular, xi_se = _by_chunks(_fit_rows(), values, weights)
    n = x.shape[1]
    return BatchFit(
        mu=loc + scale * theta[:, 0],
        sigma=scale * np.exp(theta[:, 1]),
        xi=theta[:, 2].copy(),
        nll=nll_z + n * np.log(scale),
        regular=regular,
        loc=loc,
        scale=scale,
        theta=theta,
        data=x,
        xi_se=xi_se,
    )


# --- profile likelihood of a quantile ----------------------------------------------------------


def _profile_nll(phi: Array, q: Array, gp: Array, z: Array, w: Array) -> Array:
    """NLL with the quantile at Gumbel variate `gp` fixed at `q`; phi = (log sigma, xi)."""
    sigma = jnp.exp(phi[0])
    mu = q - sigma * _expm1_over(gp, phi[1])
    return _nll(jnp.stack([mu, phi[0], phi[1]]), z, w)


def _feasible(q: Array, warm: Array, gp: Array, z: Array, w: Array) -> Array:
    """`warm` with its scale raised where needed so that every datum is inside the support.

    With the quantile fixed, raising it moves the lower end point ``q - sigma e^(xi gp) / xi``
    (xi > 0) up past the smallest datum; a larger sigma at the same xi moves it back down.
    Raising the quantile never pushes the upper end point (xi < 0) below the largest datum.
    """
    xi = warm[1]
    z_min = jnp.min(jnp.where(w > 0.0, z, jnp.inf))
    needed = (q - z_min) * xi * jnp.exp(-xi * gp)
    log_needed = jnp.log(jnp.maximum(needed, 1e-300)) + math.log(1.05)
    raise_scale = (xi > 0.0) & (needed > 0.0) & (log_needed > warm[0])
    return warm.at[0].set(jnp.where(raise_scale, log_needed, warm[0]))


def _profile_at(q: Array, warm: Array, gp: Array, z: Array, w: Array) -> tuple[Array, Array]:
    """Profile nll at `q` and its optimizing phi, from a warm start made feasible."""
    lower = jnp.asarray([-jnp.inf, _XI_BOUNDS[0]])
    upper = jnp.asarray([jnp.inf, _XI_BOUNDS[1]])
    f = functools.partial(_profile_nll, q=q, gp=gp, z=z, w=w)
    x, fx = _lm(f, _feasible(q, warm, gp, z, w), lower, upper, _PROFILE_STEPS)
    return fx, x


def _upper_root(theta: Array, nll_min: Array, crit: Array, gp: Array, z: Array, w: Array) -> Array:
    """Standardized upper limit where the quantile's profile nll rises `crit` above its minimum.

    Walks up from the estimate in doubling steps until the profile has risen `crit` (each
    profile warm-started from the last point below), then refines the bracket by the Illinois
    variant of regula falsi.
    """
    q_hat = theta[0] + jnp.exp(theta[1]) * _expm1_over(gp, theta[2])
    width = jnp.exp(theta[1])

    def walking(state: tuple[Any, ...]) -> Array:
        k, _, _, _, _, found = state
        return (k < _BRACKET_STEPS) & ~found

    def walk(state: tuple[Any, ...]) -> tuple[Any, ...]:
        k, lo, g_lo, hi, phi_lo, _ = state
        q = q_hat + width * 0.05 * 2.0**k
        f, phi = _profile_at(q, phi_lo, gp, z, w)
        g = f - nll_min - crit
        above = g >= 0.0
        return (
            k + 1,
            jnp.where(above, lo, q),
            jnp.where(above, g_lo, g),
            jnp.where(above, q, hi),
            jnp.where(above, phi_lo, phi),
            above,
        )

    start = (0, q_hat, -crit, jnp.inf, theta[1:], jnp.asarray(False))
    _, lo, g_lo, hi, phi_lo, found = jax.lax.while_loop(walking, walk, start)
    hi = jnp.where(found, hi, lo + 1.0)  # type: ignore[assignment]
    g_hi = _profile_at(hi, phi_lo, gp, z, w)[0] - nll_min - crit  # type: ignore[arg-type]

    def refining(state: tuple[Any, ...]) -> Array:
        k, lo, _, hi, _, _, _ = state
        wide = hi - lo > 1e-10 * (1.0 + jnp.abs(hi))
        return (k < _REFINEMENTS) & wide

    def refine(state: tuple[Any, ...]) -> tuple[Any, ...]:
        k, lo, g_lo, hi, g_hi, phi_lo, side = state
        gap = g_lo - g_hi
        t = jnp.clip(jnp.where(gap < 0.0, g_lo / jnp.where(gap < 0.0, gap, -1.0), 0.5), 0.02, 0.98)
        mid = lo + t * (hi - lo)
        f, phi = _profile_at(mid, phi_lo, gp, z, w)
        g = f - nll_min - crit
        above = g >= 0.0
        # Illinois: halve the function value kept on the side that did not move twice running.
        g_lo_new = jnp.where(above, jnp.where(side < 0, 0.5 * g_lo, g_lo), g)
        g_hi_new = jnp.where(above, g, jnp.where(side > 0, 0.5 * g_hi, g_hi))
        return (
            k + 1,
            jnp.where(above, lo, mid),
            g_lo_new,
            jnp.where(above, mid, hi),
            g_hi_new,
            jnp.where(above, phi_lo, phi),
            jnp.where(above, -1, 1),
        )

    state = (0, lo, g_lo, hi, g_hi, phi_lo, 0)
    _, lo, _, hi, _, _, _ = jax.lax.while_loop(refining, refine, state)
    return jnp.where(found, hi, jnp.inf)


@functools.cache
def _upper_roots() -> Any:
    return jax.jit(jax.vmap(_upper_root))


def quantile_upper_limit(
    fits: BatchFit, probability: float, crit: Float[np.ndarray, " B"] | float
) -> Float[np.ndarray, " B"]:
    """Each row's upper profile-likelihood limit of the `probability` quantile.

    The limit is where the profile negative log-likelihood of the quantile rises `crit` above
    its minimum (`crit = z**2 / 2` for a one-sided limit with normal critical value z); `inf`
    where it never does (a profile that flattens, as for a heavy tail with few maxima).

    Args:
        fits: the fits, from `fit_gev_batch`.
        probability: the quantile's probability, in (0, 1).
        crit: the rise, one per row or one for all (non-negative).

    Returns:
        The limits in data units.

    Example:
        >>> from assay.certify.gev import fit_gev
        >>> from assay.certify.gev_distribution import gev_sample
        >>> x = np.asarray(gev_sample(jax.random.key(0), 0.0, 1.0, -0.1, (1, 200)))
        >>> limit = quantile_upper_limit(fit_gev_batch(x), 0.97, 1.88**2 / 2)[0]
        >>> bool(limit > fit_gev(x[0]).quantile(0.97))
        True
    """
    if not 0.0 < probability < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {probability!r}")
    crit = np.broadcast_to(np.asarray(crit, dtype=np.float64), fits.xi.shape).copy()
    if np.any(~(crit >= 0.0)):
        raise ValueError("crit must be non-negative")
    z = (fits.data - fits.loc[:, None]) / fits.scale[:, None]
    values, weights = _pad(z)
    gp = -math.log(-math.log(probability))
    n = fits.data.shape[1]
    nll_z = fits.nll - n * np.log(fits.scale)
    with jax.enable_x64(True):
        gps = np.full(fits.xi.shape, gp)
        (roots,) = _by_chunks(_upper_roots(), fits.theta, nll_z, crit, gps, values, weights)
    return fits.loc + fits.scale * roots


def profile_excess(
    fits: BatchFit, probability: float, value: Float[np.ndarray, " B"]
) -> Float[np.ndarray, " B"]:
    """Each row's profile nll of the `probability` quantile at `value`, above its minimum.

    The signed root of twice this is the likelihood-ratio statistic the calibration
    bootstraps (`assay.certify.rules`).
    """
    z = (fits.data - fits.loc[:, None]) / fits.scale[:, None]
    values, weights = _pad(z)
    gp = -math.log(-math.log(probability))
    n = fits.data.shape[1]
    nll_z = fits.nll - n * np.log(fits.scale)
    qz = (np.asarray(value, dtype=np.float64) - fits.loc) / fits.scale
    with jax.enable_x64(True):
        gps = np.full(qz.shape, gp)
        (f,) = _by_chunks(_profile_points(), qz, fits.theta[:, 1:].copy(), gps, values, weights)
    return np.maximum(f - nll_z, 0.0)


@functools.cache
def _profile_points() -> Any:
    def one(q: Array, warm: Array, gp: Array, z: Array, w: Array) -> Array:
        return _profile_at(q, warm, gp, z, w)[0]

    return jax.jit(jax.vmap(one))
