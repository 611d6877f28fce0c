"""Sine and cosine together, vectorizable in float64 and float32 on XLA:CPU.

XLA:CPU evaluates float64 `sin` and `cos` by calling the C library once per element, and its
float32 ones, correctly rounded, as slowly as float64 arithmetic; either was a large share of the
AGV simulation's time (docs/performance.md). `sincos` computes both from one range reduction and
two polynomials written in `jax.numpy`, which XLA fuses and vectorizes with the surrounding
arithmetic; the pair is computed once (`assay.blocks.fusion`) and read by the kernels that use
it. Other dtypes (float16, bfloat16) use `jnp.sin` and `jnp.cos`.

Both algorithms reduce x = k·π/2 + r with |r| <= π/4 (Cody and Waite: π/2 split into parts
whose products with k are exact), evaluate minimax polynomials of sin and cos on r and pick and
negate by k mod 4.

- float64 is fdlibm's: π/2 in a 33-bit head (k·head exact for |k| < 2^20) and a tail, and
  fdlibm's published coefficients. The result is within 1 ulp of the correctly rounded value
  for |x| up to about 10^6; beyond, the absolute error grows like |x|·2^-53, the size of the
  rounding of x itself.
- float32 is Cephes' `sinf` and `cosf` (Moshier): π/2 in three float32 parts and their
  published degree-7 and degree-8 coefficients. The absolute error is below 1e-7 for |x| up to
  10^5 (within 2 ulp of the correctly rounded value for |x| <= 100), against XLA's correctly
  rounded float32 functions' 3e-8.

The derivative is defined exactly (d sin = cos dx, d cos = -sin dx) rather than by
differentiating the polynomials.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from assay.blocks.fusion import compute_once

__all__ = ["sincos"]

_SIN = (
    -1.66666666666666324348e-01,
    8.33333333332248946124e-03,
    -1.98412698298579493134e-04,
    2.75573137070700676789e-06,
    -2.50507602534068634195e-08,
    1.58969099521155010221e-10,
)
_COS = (
    4.16666666666666019037e-02,
    -1.38888888888741095749e-03,
    2.48015872894767294178e-05,
    -2.75573143513906633035e-07,
    2.08757232129817482790e-09,
    -1.13596475577881948265e-11,
)
_HALF_PI_HEAD = 1.57079632673412561417e00
_HALF_PI_TAIL = 6.07710050650619224932e-11
_SIN32 = (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4)
_COS32 = (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5)
_HALF_PI_PARTS32 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)


def _horner(z: Array, coefficients: tuple[float, ...]) -> Array:
    total = jnp.full_like(z, coefficients[-1])
    for c in reversed(coefficients[:-1]):
        total = c + z * total
    return total


def _float64_sincos(x: Array) -> tuple[Array, Array]:
    k = jnp.round(x * (2.0 / np.pi))
    r = (x - k * _HALF_PI_HEAD) - k * _HALF_PI_TAIL
    z = r * r
    sine = r + (z * r) * _horner(z, _SIN)
    half = 0.5 * z
    w = 1.0 - half
    cosine = w + (((1.0 - w) - half) + z * (z * _horner(z, _COS)))
    return _by_quadrant(k, sine, cosine)


def _float32_sincos(x: Array) -> tuple[Array, Array]:
    f32 = jnp.float32
    k = jnp.round(x * f32(2.0 / np.pi))
    r = x
    for part in _HALF_PI_PARTS32:
        r = r - k * f32(part)
    z = r * r
    sine = r + (z * r) * _horner(z, tuple(f32(c) for c in _SIN32))
    cosine = (f32(1.0) - f32(0.5) * z) + (z * z) * _horner(z, tuple(f32(c) for c in _COS32))
    return _by_quadrant(k, sine, cosine)


def _by_quadrant(k: Array, sine: Array, cosine: Array) -> tuple[Array, Array]:
    """(sin x, cos x) from those of r, where x = k·π/2 + r."""
    quadrant = jnp.remainder(k, 4.0)
    odd = (quadrant == 1.0) | (quadrant == 3.0)
    s, c = jnp.where(odd, cosine, sine), jnp.where(odd, sine, cosine)
    return jnp.where(quadrant >= 2.0, -s, s), jnp.where(
        (quadrant == 1.0) | (quadrant == 2.0), -c, c
    )


@jax.custom_jvp
def _sincos(x: Array) -> tuple[Array, Array]:
    # Computed once: XLA:CPU otherwise evaluates the polynomials in every kernel that reads them.
    if x.dtype == jnp.float64:
        return compute_once(_float64_sincos(x))
    if x.dtype == jnp.float32:
        return compute_once(_float32_sincos(x))
    return compute_once((jnp.sin(x), jnp.cos(x)))


@_sincos.defjvp
def _sincos_jvp(
    primals: tuple[Array], tangents: tuple[Array]
) -> tuple[tuple[Array, Array], tuple[Array, Array]]:
    (x,), (dx,) = primals, tangents
    sine, cosine = _sincos(x)
    return (sine, cosine), (cosine * dx, -sine * dx)


def sincos(x: Float[ArrayLike, "..."]) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
    """(sin x, cos x), elementwise.

    Example:
        >>> import jax.numpy as jnp
        >>> s, c = sincos(jnp.array([0.0, jnp.pi / 2]))
        >>> s.round(12), c.round(12)
        (Array([0., 1.], dtype=float64), Array([1., 0.], dtype=float64))
    """
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return _sincos(x)
