"""A gradient-following unicycle controller: turn toward and drive down -∇V.

With g = ∇V at the (estimated) position, n = |g| (1 where n < 1e-2, so a vanishing gradient does
not blow up the commands) and heading h = (cos θ, sin θ):

    ω = k_p · cross(h, -g) / n
    v = min(v_scale · max(h · (-g) / n, 0), v_max)        (v_max = 1)
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

__all__ = ["gradient_controller"]


def gradient_controller(
    heading: Float[ArrayLike, ""],
    gradient: Float[Array, "2"],
    k_p: Float[ArrayLike, ""],
    v_scale: Float[ArrayLike, ""],
    v_max: float = 1.0,
    small_gradient: float = 1e-2,
) -> Float[Array, "2"]:
    """The control [v, ω] that follows -gradient from the given heading.

    Args:
        heading: the robot's heading θ (radians).
        gradient: ∇V at the robot's position.
        k_p: the turning gain.
        v_scale: the speed gain.
        v_max: the speed limit.
        small_gradient: below this |∇V| the direction is not normalized (n = 1).

    Returns:
        [v, ω].

    Example:
        >>> import jax.numpy as jnp
        >>> gradient_controller(0.0, jnp.array([-1.0, 1.0]), 1.0, 0.5).round(3)
        Array([ 0.354, -0.707], dtype=float64)
    """
    gradient = jnp.asarray(gradient)
    if gradient.shape != (2,):
        raise ValueError(f"gradient must have shape (2,), got {gradient.shape}")
    heading = jnp.asarray(heading, dtype=gradient.dtype)
    squared = jnp.sum(gradient * gradient)
    # sqrt only of values >= small_gradient^2, so the derivative is finite at g = 0.
    small = squared < small_gradient * small_gradient
    norm = jnp.where(small, 1.0, jnp.sqrt(jnp.where(small, 1.0, squared)))
    cos, sin = jnp.cos(heading), jnp.sin(heading)
    descent = -gradient / norm
    turn = cos * descent[1] - sin * descent[0]
    along = cos * descent[0] + sin * descent[1]
    omega = k_p * turn
    v = jnp.minimum(v_scale * jnp.maximum(along, 0.0), v_max)
    return jnp.stack([v, omega])
