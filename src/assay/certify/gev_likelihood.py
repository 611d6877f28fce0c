"""The GEV likelihood of block maxima and what maximizing it needs: padding, the negative
log-likelihood and its compiled gradient and Hessian, a SciPy L-BFGS-B driver, starting values.

Fits work on standardized data ``z = (x - mean) / sd`` and in float64 (callers enter
``jax.enable_x64(True)``). Data are padded to a few bucket sizes with zero weights, so each
compiled likelihood serves every sample size of its bucket.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize
from jaxtyping import Array, ArrayLike

from assay.certify.gev_distribution import gev_logpdf

_XI_BOUNDS = (-1.0, 2.0)
"""Shape range searched by maximum likelihood: for xi < -1 the likelihood is unbounded."""

_PENALTY = 1e10
"""Objective value returned to SciPy for a parameter vector outside the data's support."""


def _padded(z: ArrayLike, size: int = 0, minimum: int = 16) -> Array:
    """Data as a (2, m) array of values and 0/1 weights, m the power of two at or above
    max(`minimum`, z.size, `size`).

    Padding to a few bucket sizes lets the jitted likelihoods compile once per bucket rather
    than once per sample size (`size` pads several samples to one bucket); padded entries
    repeat a data value and have weight 0.
    """
    z = np.asarray(z, dtype=np.float64)
    m = 1 << (max(minimum, z.size, size) - 1).bit_length()
    values = np.full(m, z[0])
    values[: z.size] = z
    weights = np.zeros(m)
    weights[: z.size] = 1.0
    return jnp.asarray(np.stack([values, weights]))


def _sum_ll(ll: Array, zw: Array) -> Array:
    return jnp.sum(jnp.where(zw[1] > 0.0, ll, 0.0))


def _nll(theta: Array, zw: Array) -> Array:
    """Negative log-likelihood in (mu, log sigma, xi) of padded data."""
    return -_sum_ll(gev_logpdf(zw[0], theta[0], jnp.exp(theta[1]), theta[2]), zw)


def _nll_natural(params: Array, zw: Array) -> Array:
    """Negative log-likelihood in (mu, sigma, xi) of padded data."""
    return -_sum_ll(gev_logpdf(zw[0], params[0], params[1], params[2]), zw)


_nll_vg = jax.jit(jax.value_and_grad(_nll))
_nll_hess = jax.jit(jax.hessian(_nll_natural))
_nll_jit = jax.jit(_nll)


def _scipy_fun(vg: Any, *args: Any) -> Any:
    """Wrap a jitted value-and-grad for SciPy: float64 numpy out, a penalty where not finite.

    The wrapper remembers the best finite point it was called at (``fun.best``), for when the
    optimizer ends on an infeasible point (a flat direction leading out of the support).
    """
    best: list[Any] = [math.inf, None]

    def fun(v: np.ndarray) -> tuple[float, np.ndarray]:
        val, grad = vg(jnp.asarray(v), *args)
        val = float(val)
        grad = np.asarray(grad, dtype=np.float64)
        if not (math.isfinite(val) and np.all(np.isfinite(grad))):
            return _PENALTY, np.zeros_like(grad)
        if val < best[0]:
            best[0], best[1] = val, np.array(v, dtype=np.float64)
        return val, grad

    fun.best = best  # type: ignore[attr-defined]
    return fun


_LBFGSB_OPTIONS = {"maxiter": 500, "ftol": 1e-15, "gtol": 1e-10}
"""Tolerances of the GEV fits and profiles."""


def _minimize(
    vg: Any,
    starts: list[np.ndarray],
    bounds: list[Any],
    *args: Any,
    first: bool = False,
    stop: Callable[[Any], bool] | None = None,
    options: Mapping[str, float] = _LBFGSB_OPTIONS,
) -> Any:
    """L-BFGS-B from each feasible start; the best finite result (or None).

    With ``first``, stop at the first start that converges (warm-started profiles);
    ``stop(result)`` ends the search early too (a GPD fit that runs into the shape's lower
    limit). ``options`` are SciPy's L-BFGS-B tolerances.
    """
    best = None
    for x0 in starts:
        fun = _scipy_fun(vg, *args)
        if fun(x0)[0] >= _PENALTY:
            continue
        res = scipy.optimize.minimize(
            fun, x0, jac=True, method="L-BFGS-B", bounds=bounds, options=dict(options)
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


def _lmoment_start(z: np.ndarray) -> np.ndarray:
    """Hosking's (1985) probability-weighted-moment estimates as (mu, log sigma, xi)."""
    x = np.sort(z)
    n = x.size
    i = np.arange(n)
    b0 = x.mean()
    b1 = np.sum(i / (n - 1) * x) / n
    b2 = np.sum(i * (i - 1) / ((n - 1) * (n - 2)) * x) / n
    l1, l2, l3 = b0, 2 * b1 - b0, 6 * b2 - 6 * b1 + b0
    t3 = l3 / l2
    c = 2.0 / (3.0 + t3) - math.log(2.0) / math.log(3.0)
    k = float(np.clip(7.8590 * c + 2.9554 * c**2, -0.9, 0.9))  # Hosking's k = -xi
    if abs(k) < 1e-6:
        sigma = l2 / math.log(2.0)
        mu = l1 - np.euler_gamma * sigma
    else:
        g = math.gamma(1.0 + k)
        sigma = l2 * k / ((1.0 - 2.0**-k) * g)
        mu = l1 - sigma * (1.0 - g) / k
    return np.array([mu, math.log(max(sigma, 1e-8)), -k])


def _gumbel_start(z: np.ndarray) -> np.ndarray:
    """Method-of-moments Gumbel start (always inside the support)."""
    sigma = math.sqrt(6.0) * float(np.std(z)) / math.pi
    return np.array([float(np.mean(z)) - np.euler_gamma * sigma, math.log(sigma), 0.0])


def _standardize(data: np.ndarray) -> tuple[float, float]:
    return float(np.mean(data)), float(np.std(data))
