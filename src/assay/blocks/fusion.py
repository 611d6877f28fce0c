"""Values computed once per XLA:CPU kernel graph instead of once per kernel that uses them.

XLA:CPU fuses a chain of cheap elementwise operations (additions, multiplications, selects) into
every kernel that consumes its result, so a value used by several kernels is computed again in
each. A floating-point division is an expensive operation that XLA does not duplicate: a kernel
ends with it and the others read its result. `compute_once` divides by a one that XLA cannot fold
(1 + 0·x, since x·0 is not simplified for floats), which ends the chain in one kernel. Its
derivative is the identity, and the tangent is divided by the same one, so that the reverse
pass of a scan keeps the boundaries of the forward one.

In the AGV simulation the heading's sine and cosine were evaluated in 16 kernels per step and
the nearest-obstacle search in 4; with both computed once, a step had 1,251 instead of 2,826
operations and a run took less time; in the box-pushing case, the identity derivative made value
and gradient faster than differentiating the division (docs/performance.md has the figures).
"""

from __future__ import annotations

from typing import TypeVar

import jax
import jax.numpy as jnp
from jaxtyping import Array

__all__ = ["compute_once"]

T = TypeVar("T")


@jax.custom_jvp
def _boundary(value: Array) -> Array:
    return value / (1.0 + 0.0 * value)


@_boundary.defjvp
def _boundary_jvp(primals: tuple[Array], tangents: tuple[Array]) -> tuple[Array, Array]:
    # The derivative is the identity, with the tangent divided by the same one: the reverse
    # pass keeps the boundary too, without the 0·x terms that differentiating the division
    # would add to every kernel of it.
    (value,), (tangent,) = primals, tangents
    return _boundary(value), tangent / (1.0 + 0.0 * value)


def _divide_by_one(value: Array) -> Array:
    value = jnp.asarray(value)
    if not jnp.issubdtype(value.dtype, jnp.floating):
        raise TypeError(
            f"compute_once takes floating-point values, got dtype {value.dtype}; convert "
            "integers (indices, counts) to a float type that holds them exactly first"
        )
    return _boundary(value)


def compute_once(values: T) -> T:
    """`values` (an array or a pytree of arrays), as a fusion boundary for XLA:CPU.

    The result equals the input exactly where it is finite and normal (x / 1 is x); where an
    entry is ±inf or NaN the result is NaN, and subnormal entries become zero, as in any
    XLA:CPU arithmetic (it flushes denormals). Use it on cheap chains of operations whose result
    several later computations read, and measure: each use costs one division per element.

    Example:
        >>> import jax.numpy as jnp
        >>> compute_once((jnp.array([0.5, -2.0]), jnp.array([3.0])))
        (Array([ 0.5, -2. ], dtype=float64), Array([3.], dtype=float64))
    """
    return jax.tree.map(_divide_by_one, values)
