"""A gradient-following unicycle controller: turn toward and drive down -∇V.

With g = ∇V at the (estimated) position, n = |g| (1 where n < 1e-2, so a vanishing gradient does
not blow up the commands) and heading h = (cos θ, sin θ):

    ω = k_p · cross(h, -g) / n
    v = min(v_scale · max(h · (-g) / n, 0), v_max)        (v_max = 1)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import ArrayLike, Float

from assay.blocks import entries as _entries
from assay.blocks.entries import Vector
from assay.blocks.trig import sincos

__all__ = ["gradient_controller"]


def gradient_controller(
    heading: Float[ArrayLike, ""],
    gradient: Vector,
    k_p: Float[ArrayLike, ""],
    v_scale: Float[ArrayLike, ""],
    v_max: float = 1.0,
    small_gradient: float = 1e-2,
) -> Vector:
    """The control [v, ω] that follows -gradient from the given heading.

    Args:
        heading: the robot's heading θ (radians).
        gradient: ∇V at the robot's position, an array of shape (2,) or a tuple of 2 scalars.
        k_p: the turning gain.
        v_scale: the speed gain.
        v_max: the speed limit.
        small_gradient: below this |∇V| the direction is not normalized (n = 1).

    Returns:
        [v, ω], in the form of `gradient`.

    Example:
        >>> import jax.numpy as jnp
        >>> gradient_controller(0.0, jnp.array([-1.0, 1.0]), 1.0, 0.5).round(3)
        Array([ 0.354, -0.707], dtype=float64)
    """
    gx, gy = _entries.vector(gradient, 2, "gradient")
    heading = jnp.asarray(heading, dtype=gx.dtype)
    squared = gx * gx + gy * gy
    # sqrt only of values >= small_gradient^2, so the derivative is finite at g = 0.
    small = squared < small_gradient * small_gradient
    one = jnp.ones_like(squared)
    norm = jax.lax.select(small, one, jnp.sqrt(jax.lax.select(small, one, squared)))
    sine, cosine = sincos(heading)
    descent_x, descent_y = -gx / norm, -gy / norm
    omega = k_p * (cosine * descent_y - sine * descent_x)
    along = cosine * descent_x + sine * descent_y
    v = jnp.minimum(v_scale * jnp.maximum(along, 0.0), v_max)
    return _entries.pack(gradient, [v, omega])
