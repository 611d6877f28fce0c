"""The generalized extreme value (GEV) distribution: density, distribution function, quantile,
sampling and end point.

Sign convention is Coles' (2001): the shape ``xi < 0`` means a bounded upper tail with end point
``mu - sigma / xi``; ``xi = 0`` is the Gumbel distribution; ``xi > 0`` a heavy (Fréchet) tail.
``scipy.stats.genextreme`` uses ``c = -xi``.

The functions are pure JAX and differentiable everywhere in the support, including through
``xi = 0``: every expression is written in terms of the two functions ``log1p(xi z) / xi`` and
``expm1(xi g) / xi``, evaluated by a short Taylor series when their argument is small, so there
is no ``0 / 0`` at the Gumbel limit.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from assay._types import Key

__all__ = ["gev_cdf", "gev_endpoint", "gev_logpdf", "gev_quantile", "gev_sample"]

_SERIES_CUTOFF = 1e-3
"""Below this |argument| the log1p/expm1 quotients use a 5-term series (error < 2e-16)."""


def _log1p_over(z: Array, xi: Array) -> tuple[Array, Array]:
    """``log1p(xi z) / xi`` (-> z as xi -> 0) and whether ``1 + xi z > 0``."""
    u = xi * z
    inside = u > -1.0
    small = jnp.abs(u) < _SERIES_CUTOFF
    series = z * (1.0 - u / 2.0 + u**2 / 3.0 - u**3 / 4.0 + u**4 / 5.0)
    ok = inside & ~small
    u_safe = jnp.where(ok, u, 1.0)
    xi_safe = jnp.where(ok, xi, 1.0)
    y = jnp.where(small, series, jnp.log1p(u_safe) / xi_safe)
    return y, inside


def _expm1_over(g: Array, xi: Array) -> Array:
    """``expm1(xi g) / xi`` (-> g as xi -> 0) for finite g."""
    v = xi * g
    small = jnp.abs(v) < _SERIES_CUTOFF
    series = g * (1.0 + v / 2.0 + v**2 / 6.0 + v**3 / 24.0 + v**4 / 120.0)
    v_safe = jnp.where(small, 1.0, v)
    xi_safe = jnp.where(small, 1.0, xi)
    return jnp.where(small, series, jnp.expm1(v_safe) / xi_safe)


def _from_gumbel(g: Array, mu: Array, sigma: Array, xi: Array) -> Array:
    """Map a standard Gumbel variate (or ``-log(-log p)``, possibly +-inf) to the GEV scale."""
    finite = jnp.isfinite(g)
    g_safe = jnp.where(finite, g, 0.0)
    xi_nz = jnp.where(xi == 0.0, 1.0, xi)
    end = mu - sigma / xi_nz
    top = jnp.where(xi < 0.0, end, jnp.inf)
    bottom = jnp.where(xi > 0.0, end, -jnp.inf)
    inner = mu + sigma * _expm1_over(g_safe, xi)
    return jnp.where(finite, inner, jnp.where(g > 0.0, top, bottom))


def gev_logpdf(x: ArrayLike, mu: ArrayLike, sigma: ArrayLike, xi: ArrayLike) -> Float[Array, "..."]:
    """Log density of GEV(mu, sigma, xi) (Coles' sign convention).

    ``-inf`` outside the support and on its boundary (where the density is 0 for ``xi > -1``);
    never NaN for finite parameters with ``sigma > 0``.

    Args:
        x: points.
        mu: location.
        sigma: scale, positive.
        xi: shape; ``xi < 0`` has a bounded upper tail.

    Returns:
        The log density, broadcast over the arguments.

    Example:
        >>> float(gev_logpdf(0.0, 0.0, 1.0, 0.0))  # Gumbel: log(exp(-1))
        -1.0
    """
    x, mu, sigma, xi = (jnp.asarray(a, dtype=float) for a in (x, mu, sigma, xi))
    z = (x - mu) / sigma
    y, inside = _log1p_over(z, xi)
    y = jnp.where(inside, y, 0.0)
    inner = -jnp.log(sigma) - (1.0 + xi) * y - jnp.exp(-y)
    # On the boundary 1 + xi z = 0 with xi <= -1 the density is 1/sigma (xi = -1) or +inf.
    on_edge = (xi * z == -1.0) & (xi <= -1.0)
    edge = jnp.where(xi == -1.0, -jnp.log(sigma), jnp.inf)
    return jnp.where(inside, inner, jnp.where(on_edge, edge, -jnp.inf))


def gev_cdf(x: ArrayLike, mu: ArrayLike, sigma: ArrayLike, xi: ArrayLike) -> Float[Array, "..."]:
    """Distribution function ``exp(-(1 + xi z)^(-1/xi))``: 0 below and 1 above the support.

    Args:
        x: points.
        mu: location.
        sigma: scale, positive.
        xi: shape (Coles' convention).

    Returns:
        P(X <= x), broadcast over the arguments.

    Example:
        >>> round(float(gev_cdf(0.0, 0.0, 1.0, 0.0)), 6)  # exp(-1)
        0.367879
    """
    x, mu, sigma, xi = (jnp.asarray(a, dtype=float) for a in (x, mu, sigma, xi))
    z = (x - mu) / sigma
    y, inside = _log1p_over(z, xi)
    y = jnp.where(inside, y, 0.0)
    outside = jnp.where(xi < 0.0, 1.0, 0.0)
    return jnp.where(inside, jnp.exp(-jnp.exp(-y)), outside)


def gev_quantile(
    p: ArrayLike, mu: ArrayLike, sigma: ArrayLike, xi: ArrayLike
) -> Float[Array, "..."]:
    """Quantile function ``mu + sigma ((-log p)^(-xi) - 1) / xi``.

    ``p = 1`` gives the upper end point (``inf`` unless ``xi < 0``), ``p = 0`` the lower one;
    ``p`` outside [0, 1] gives NaN.

    Args:
        p: probabilities.
        mu: location.
        sigma: scale, positive.
        xi: shape (Coles' convention).

    Returns:
        The quantiles, broadcast over the arguments.

    Example:
        >>> float(gev_quantile(1.0, 0.0, 1.0, -0.5))  # end point mu - sigma / xi
        2.0
    """
    p, mu, sigma, xi = (jnp.asarray(a, dtype=float) for a in (p, mu, sigma, xi))
    g = -jnp.log(-jnp.log(p))
    return _from_gumbel(g, mu, sigma, xi)


def gev_sample(
    key: Key, mu: ArrayLike, sigma: ArrayLike, xi: ArrayLike, shape: tuple[int, ...]
) -> Float[Array, "..."]:
    """Draw GEV(mu, sigma, xi) variates by transforming standard Gumbel draws.

    Args:
        key: JAX random key.
        mu: location (broadcastable to ``shape``).
        sigma: scale, positive.
        xi: shape (Coles' convention).
        shape: output shape.

    Returns:
        An array of ``shape`` draws.

    Example:
        >>> x = gev_sample(jax.random.key(0), 0.0, 1.0, -0.5, (1000,))
        >>> bool(x.max() <= 2.0)
        True
    """
    mu, sigma, xi = (jnp.asarray(a, dtype=float) for a in (mu, sigma, xi))
    g = jax.random.gumbel(key, shape, dtype=mu.dtype)
    return _from_gumbel(g, mu, sigma, xi)


def gev_endpoint(mu: ArrayLike, sigma: ArrayLike, xi: ArrayLike) -> Float[Array, "..."]:
    """Upper end point of the support: ``mu - sigma / xi`` for ``xi < 0``, ``inf`` otherwise.

    Args:
        mu: location.
        sigma: scale, positive.
        xi: shape (Coles' convention).

    Returns:
        The end point, broadcast over the arguments.

    Example:
        >>> float(gev_endpoint(1.0, 2.0, -0.5))
        5.0
    """
    mu, sigma, xi = (jnp.asarray(a, dtype=float) for a in (mu, sigma, xi))
    xi_nz = jnp.where(xi < 0.0, xi, -1.0)
    return jnp.where(xi < 0.0, mu - sigma / xi_nz, jnp.inf)


def _gev_np(fn: Any, *args: Any) -> np.ndarray:
    """`fn` (one of the functions above) on float64 arguments, as a float64 NumPy array."""
    with jax.enable_x64(True):
        return np.asarray(_compiled(fn)(*(jnp.asarray(a, dtype=jnp.float64) for a in args)))


@functools.cache
def _compiled(fn: Any) -> Any:
    """`fn` compiled once per argument shape (op by op, a figure's CDF curve compiled every
    elementwise operation: docs/performance.md)."""
    return jax.jit(fn)
