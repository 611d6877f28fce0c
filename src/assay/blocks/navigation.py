"""A navigation function with disc obstacles and its gradient.

    V(p) = a |p - goal|^2 + c / d(p),   d(p) = max(min_i |p - o_i|^2 - r^2, d_min)

with a = 2, c = 0.05 and d_min = 0.005 in the paper's AGV case. The nearest obstacle is chosen
by its index, and d is then recomputed from that obstacle, rather than taken from `jnp.min` over
the obstacles (which gave results under `jit` that differed from eager evaluation on XLA:CPU).
Since the clip is monotone, clipping the minimum equals the minimum of the clipped values.

For up to `_UNROLLED_MAX` obstacles the index is found by a running strict comparison over the
obstacles (argmin semantics: the first index of the minimum), which XLA fuses into one loop; under
`vmap` it was 8x faster than `jnp.argmin` with a one-hot or `take` selection. More obstacles use
`jnp.argmin` and `take`.

With `smoothing = τ > 0` both the minimum and the clip are replaced by smooth versions: the two
smallest clearances are blended with the polynomial smooth minimum of width τ (equal to the
minimum where they differ by more than τ, at most τ/4 below it), and the clip at d_min is the
same blend's smooth maximum. V is then continuous, and continuously differentiable except where
three clearances lie within τ of each other: the controller that follows ∇V no longer jumps
where the nearest obstacle changes or the clip engages, and simulated trajectories become
differentiable functions of the design (an exact V makes single runs' costs jump, which stalls
quasi-Newton line searches).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, Int

__all__ = [
    "navigation_gradient",
    "navigation_value",
    "navigation_value_and_gradient",
    "nearest_obstacle",
]


_UNROLLED_MAX = 32


def _squared_norm(v: Array) -> Array:
    """|v|^2 of a 2-vector as v0^2 + v1^2: a `jnp.sum` here became a YNNPACK reduction of its
    own under `vmap` on XLA:CPU, outside the fused elementwise loop."""
    return v[0] * v[0] + v[1] * v[1]


def nearest_obstacle(
    position: Float[Array, "2"], centers: Float[ArrayLike, "m 2"]
) -> tuple[Int[Array, ""], Float[Array, "2"]]:
    """The index of the obstacle centre nearest to `position` (first on ties) and that centre.

    Example:
        >>> import jax.numpy as jnp
        >>> centers = jnp.array([[3.0, 0.0], [0.0, 0.0]])
        >>> index, center = nearest_obstacle(jnp.array([1.0, 0.0]), centers)
        >>> int(index)
        1
    """
    position = jnp.asarray(position)
    centers = jnp.asarray(centers, dtype=position.dtype)
    if centers.ndim != 2 or centers.shape[1] != 2 or centers.shape[0] < 1:
        raise ValueError(
            f"obstacle centers must have shape (m, 2) with m >= 1, got {centers.shape}"
        )
    if position.shape != (2,):
        raise ValueError(f"position must have shape (2,), got {position.shape}")
    dx = position[0] - centers[:, 0]
    dy = position[1] - centers[:, 1]
    squared = dx * dx + dy * dy
    if centers.shape[0] > _UNROLLED_MAX:
        index = jnp.argmin(squared)
        return index, centers[index]
    best, index = squared[0], jnp.zeros((), dtype=jnp.int32)
    cx, cy = centers[0, 0], centers[0, 1]
    for i in range(1, centers.shape[0]):
        closer = squared[i] < best
        best = jnp.where(closer, squared[i], best)
        index = jnp.where(closer, i, index)
        cx = jnp.where(closer, centers[i, 0], cx)
        cy = jnp.where(closer, centers[i, 1], cy)
    return index, jnp.stack([cx, cy])


def _nearest(
    position: Array, centers: Array, radius: ArrayLike, clearance_min: float
) -> tuple[Array, Array, Array]:
    """(clipped clearance d, offset p - o*, whether d was clipped) for the nearest obstacle."""
    _, center = nearest_obstacle(position, centers)
    offset = position - center
    radius = jnp.asarray(radius, dtype=position.dtype)
    raw = _squared_norm(offset) - radius * radius
    clipped = raw <= clearance_min
    return jnp.where(clipped, clearance_min, raw), offset, clipped


def _blend(a: Array, b: Array, width: float) -> tuple[Array, Array]:
    """The polynomial smooth minimum of a and b, and its weight h = ∂/∂a (1 - h = ∂/∂b).

    smin = h a + (1 - h) b - width h (1 - h), h = clip(1/2 + (b - a) / (2 width), 0, 1): equal
    to min(a, b) where |a - b| >= width, below it by at most width / 4, and continuously
    differentiable.
    """
    weight = jnp.clip(0.5 + (b - a) / (2.0 * width), 0.0, 1.0)
    return weight * a + (1.0 - weight) * b - width * weight * (1.0 - weight), weight


def _smooth_clearance(
    position: Array, centers: Array, radius: ArrayLike, clearance_min: float, smoothing: float
) -> tuple[Array, Array]:
    """d_τ(p) and its gradient ∂d_τ/∂p: the smooth minimum of the two smallest clearances.

    One pass over the obstacles keeps the nearest and the second-nearest (strict comparisons,
    as in `nearest_obstacle`); their clearances |p - o|^2 - r^2 are blended with the polynomial
    smooth minimum and the clip at d_min is the same blend's smooth maximum, -smin(-d, -d_min).
    Blending the two smallest is continuous because the two smallest values are, and equals a
    blend of all obstacles wherever at most two clearances lie within τ of each other. Only
    multiplications and comparisons: a fold of the blend over every obstacle cost 2.6x the exact
    function, a log-sum-exp softmin 8x.
    """
    # Pick the two centres from values without gradient and recompute the clearances from them,
    # so that the backward pass runs through two obstacles, not through the selection chain
    # (selecting the offsets themselves made value and gradient 2.8x slower). Scalar components
    # rather than (m, 2) arrays: under vmap XLA fuses the pass into one loop.
    x, y = jax.lax.stop_gradient(position[0]), jax.lax.stop_gradient(position[1])

    def squared(i: int) -> Array:
        dx, dy = x - centers[i, 0], y - centers[i, 1]
        return dx * dx + dy * dy

    best, bx, by = squared(0), centers[0, 0], centers[0, 1]
    if centers.shape[0] == 1:
        second, sx, sy = best, bx, by
    else:
        second, sx, sy = squared(1), centers[1, 0], centers[1, 1]
        swap = second < best
        best, second = jnp.where(swap, second, best), jnp.where(swap, best, second)
        bx, sx = jnp.where(swap, sx, bx), jnp.where(swap, bx, sx)
        by, sy = jnp.where(swap, sy, by), jnp.where(swap, by, sy)
    for i in range(2, centers.shape[0]):
        distance = squared(i)
        first = distance < best
        runner_up = distance < second
        second = jnp.where(first, best, jnp.where(runner_up, distance, second))
        sx = jnp.where(first, bx, jnp.where(runner_up, centers[i, 0], sx))
        sy = jnp.where(first, by, jnp.where(runner_up, centers[i, 1], sy))
        best = jnp.where(first, distance, best)
        bx = jnp.where(first, centers[i, 0], bx)
        by = jnp.where(first, centers[i, 1], by)
    radius_squared = jnp.asarray(radius, dtype=position.dtype) ** 2
    to_nearest = position - jnp.stack([bx, by])
    to_second = position - jnp.stack([sx, sy])
    nearest = _squared_norm(to_nearest) - radius_squared
    if centers.shape[0] > 1:
        runner_up_clearance = _squared_norm(to_second) - radius_squared
        nearest, weight = _blend(nearest, runner_up_clearance, smoothing)
        gradient = 2.0 * (weight * to_nearest + (1.0 - weight) * to_second)
    else:
        gradient = 2.0 * to_nearest
    negated, weight = _blend(-nearest, jnp.asarray(-clearance_min, position.dtype), smoothing)
    return -negated, weight * gradient


def _check_smoothing(smoothing: float) -> None:
    if not smoothing >= 0:
        raise ValueError(f"smoothing must be >= 0 (0 for the exact function), got {smoothing!r}")


def navigation_value(
    position: Float[Array, "2"],
    centers: Float[ArrayLike, "m 2"],
    radius: float,
    goal: Float[ArrayLike, "2"] | tuple[float, float] = (0.0, 0.0),
    attraction: float = 2.0,
    barrier: float = 0.05,
    clearance_min: float = 0.005,
    smoothing: float = 0.0,
) -> Float[Array, ""]:
    """V(p) = attraction |p - goal|^2 + barrier / max(min_i |p - o_i|^2 - r^2, clearance_min).

    Example:
        >>> import jax.numpy as jnp
        >>> float(navigation_value(jnp.array([1.0, 0.0]), jnp.array([[3.0, 0.0]]), 1.0))
        2.0166...
    """
    _check_smoothing(smoothing)
    position = jnp.asarray(position)
    goal = jnp.asarray(goal, dtype=position.dtype)
    centers = jnp.asarray(centers, dtype=position.dtype)
    if smoothing > 0:
        clearance, _ = _smooth_clearance(position, centers, radius, clearance_min, smoothing)
    else:
        clearance, _, _ = _nearest(position, centers, radius, clearance_min)
    to_goal = position - goal
    return attraction * _squared_norm(to_goal) + barrier / clearance


def navigation_value_and_gradient(
    position: Float[Array, "2"],
    centers: Float[ArrayLike, "m 2"],
    radius: float,
    goal: Float[ArrayLike, "2"] | tuple[float, float] = (0.0, 0.0),
    attraction: float = 2.0,
    barrier: float = 0.05,
    clearance_min: float = 0.005,
    smoothing: float = 0.0,
) -> tuple[Float[Array, ""], Float[Array, "2"]]:
    """V(p) and its analytic gradient ∇V(p) (for the exact V, zero barrier gradient where the
    clip is active).

    ∇V = 2 a (p - goal) - c / d^2 · 2 (p - o*) with o* the nearest obstacle.

    Example:
        >>> import jax.numpy as jnp
        >>> p = jnp.array([1.0, 0.0])
        >>> value, grad = navigation_value_and_gradient(p, jnp.zeros((1, 2)), 0.1)
        >>> grad.shape
        (2,)
    """
    _check_smoothing(smoothing)
    position = jnp.asarray(position)
    goal = jnp.asarray(goal, dtype=position.dtype)
    to_goal = position - goal
    if smoothing > 0:
        centers = jnp.asarray(centers, dtype=position.dtype)
        clearance, clearance_gradient = _smooth_clearance(
            position, centers, radius, clearance_min, smoothing
        )
        value = attraction * _squared_norm(to_goal) + barrier / clearance
        gradient = 2.0 * attraction * to_goal - barrier / (clearance * clearance) * (
            clearance_gradient
        )
        return value, gradient
    clearance, offset, clipped = _nearest(position, jnp.asarray(centers), radius, clearance_min)
    value = attraction * _squared_norm(to_goal) + barrier / clearance
    barrier_slope = jnp.where(clipped, 0.0, -barrier / (clearance * clearance))
    gradient = 2.0 * attraction * to_goal + barrier_slope * 2.0 * offset
    return value, gradient


def navigation_gradient(
    position: Float[Array, "2"],
    centers: Float[ArrayLike, "m 2"],
    radius: float,
    goal: Float[ArrayLike, "2"] | tuple[float, float] = (0.0, 0.0),
    attraction: float = 2.0,
    barrier: float = 0.05,
    clearance_min: float = 0.005,
    smoothing: float = 0.0,
) -> Float[Array, "2"]:
    """∇V(p), as in `navigation_value_and_gradient`.

    Example:
        >>> import jax.numpy as jnp
        >>> navigation_gradient(jnp.array([1.0, 0.0]), jnp.array([[5.0, 5.0]]), 0.1).shape
        (2,)
    """
    return navigation_value_and_gradient(
        position, centers, radius, goal, attraction, barrier, clearance_min, smoothing
    )[1]
