"""A navigation function with disc obstacles and its gradient.

    V(p) = a |p - goal|^2 + c / d(p),   d(p) = max(min_i |p - o_i|^2 - r^2, d_min)

with a = 2, c = 0.05 and d_min = 0.005 in the paper's AGV case. The nearest obstacle is chosen
by its index, and d is then recomputed from that obstacle, rather than taken from `jnp.min` over
the obstacles (which gave results under `jit` that differed from eager evaluation on XLA:CPU).
Since the clip is monotone, clipping the minimum equals the minimum of the clipped values.

For up to `_UNROLLED_MAX` obstacles the index is found by a running strict comparison over the
obstacles (argmin semantics: the first index of the minimum), which XLA fuses into one loop; under
`vmap` it is faster than `jnp.argmin` with a one-hot or `take` selection (docs/performance.md).
More obstacles use `jnp.argmin` and `take`.

With `smoothing = τ > 0` both the minimum and the clip are replaced by smooth versions: the two
smallest clearances are blended with the polynomial smooth minimum of width τ (equal to the
minimum where they differ by more than τ, at most τ/4 below it), and the clip at d_min is the
same blend's smooth maximum. V is then continuous, and continuously differentiable except where
three clearances lie within τ of each other: the controller that follows ∇V no longer jumps
where the nearest obstacle changes or the clip engages, and simulated trajectories become
differentiable functions of the design (an exact V makes single runs' costs jump, which stalls
quasi-Newton line searches).

Positions are arrays of shape (2,) or tuples of two scalars (`assay.blocks.entries`); a gradient
comes back in the form of the position.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.ad_checkpoint import checkpoint_name
from jaxtyping import Array, ArrayLike, Float, Int

from assay.blocks import entries as _entries
from assay.blocks.entries import Vector
from assay.blocks.fusion import compute_once

__all__ = [
    "SELECTED_OBSTACLES",
    "navigation_gradient",
    "navigation_value",
    "navigation_value_and_gradient",
    "nearest_obstacle",
]


_UNROLLED_MAX = 32


def nearest_obstacle(
    position: Vector, centers: Float[ArrayLike, "m 2"]
) -> tuple[Int[Array, ""], Float[Array, "2"]]:
    """The index of the obstacle centre nearest to `position` (first on ties) and that centre.

    Example:
        >>> import jax.numpy as jnp
        >>> centers = jnp.array([[3.0, 0.0], [0.0, 0.0]])
        >>> index, center = nearest_obstacle(jnp.array([1.0, 0.0]), centers)
        >>> int(index)
        1
    """
    x, y = _entries.vector(position, 2, "position")
    return _nearest_center(x, y, _check_centers(centers, x.dtype))


_Centers = tuple[Array, list[tuple[Any, Any]]]
"""Obstacle centres as an (m, 2) array and as m (x, y) pairs (see `_check_centers`)."""


def _check_centers(centers: ArrayLike, dtype: Any) -> _Centers:
    """The centres as an array and as (x, y) pairs: Python floats where the centres are
    constants, so that the unrolled passes trace no indexing operations."""
    array = jnp.asarray(centers, dtype=dtype)
    if array.ndim != 2 or array.shape[1] != 2 or array.shape[0] < 1:
        raise ValueError(f"obstacle centers must have shape (m, 2) with m >= 1, got {array.shape}")
    if isinstance(centers, jax.core.Tracer):
        return array, [(array[i, 0], array[i, 1]) for i in range(array.shape[0])]
    values = np.asarray(centers, dtype=np.float64)
    return array, [(float(cx), float(cy)) for cx, cy in values]


SELECTED_OBSTACLES = "assay.navigation.selected_obstacles"
"""The checkpoint name of the selected obstacle centres. The selection has no gradient; a scan
body under `jax.checkpoint(..., policy=jax.checkpoint_policies.save_only_these_names(
SELECTED_OBSTACLES))` saves the centres instead of repeating the selection in the reverse pass
(the AGV's value and gradient compile and run faster so; docs/performance.md)."""


def _tagged(value: Any, dtype: Any) -> Array:
    return checkpoint_name(jnp.asarray(value, dtype), SELECTED_OBSTACLES)


def _select(predicate: Array, on_true: Any, on_false: Any, dtype: Any) -> Array:
    """`jnp.where` for scalars of one dtype, as a single primitive (no nested jit to trace)."""
    return jax.lax.select(predicate, jnp.asarray(on_true, dtype), jnp.asarray(on_false, dtype))


def _centers_at(indices: list[Array], centers: _Centers, dtype: Any) -> list[tuple[Array, Array]]:
    """The centres (x, y) at `indices`, the int32 results of an unrolled selection pass.

    The indices are packed into one float (base a power of two, so packing and unpacking are
    exact) and computed once (`assay.blocks.fusion`): XLA:CPU otherwise repeats the whole pass
    in every kernel that reads a selected coordinate (four times per step in the AGV case).
    """
    array, pairs = centers
    base = 1 << max(len(pairs) - 1, 1).bit_length()
    code = jnp.zeros((), dtype)
    for index in indices:
        code = code * base + index.astype(dtype)
    code = compute_once(code)
    unpacked = []
    for _ in indices:
        rest = jnp.floor(code * (1.0 / base))
        unpacked.append((code - rest * base).astype(jnp.int32))
        code = rest

    def coordinate(column: int, i: Array) -> Array:
        return _tagged(array[:, column].at[i].get(mode="promise_in_bounds"), dtype)

    return [(coordinate(0, i), coordinate(1, i)) for i in reversed(unpacked)]


def _nearest_center(x: Array, y: Array, centers: _Centers) -> tuple[Array, Array]:
    array, pairs = centers
    if len(pairs) > _UNROLLED_MAX:
        dx, dy = x - array[:, 0], y - array[:, 1]
        index = jnp.argmin(dx * dx + dy * dy)
        return index, array[index]

    def squared(i: int) -> Array:
        dx, dy = x - pairs[i][0], y - pairs[i][1]
        return dx * dx + dy * dy

    dtype = x.dtype
    best, index = squared(0), jnp.zeros((), dtype=jnp.int32)
    for i in range(1, len(pairs)):
        distance = squared(i)
        closer = distance < best
        best = _select(closer, distance, best, dtype)
        index = _select(closer, i, index, jnp.int32)
    [(cx, cy)] = _centers_at([index], centers, dtype)
    return index, jnp.stack([cx, cy])


def _nearest(
    x: Array,
    y: Array,
    centers: _Centers,
    radius: ArrayLike,
    clearance_min: float,
) -> tuple[Array, Array, Array, Array]:
    """(clipped clearance d, offset p - o* as x and y, whether d was clipped) for the nearest
    obstacle."""
    _, center = _nearest_center(x, y, centers)
    offset_x, offset_y = x - center[0], y - center[1]
    radius = jnp.asarray(radius, dtype=x.dtype)
    raw = offset_x * offset_x + offset_y * offset_y - radius * radius
    clipped = raw <= clearance_min
    return _select(clipped, clearance_min, raw, x.dtype), offset_x, offset_y, clipped


def _blend(a: Array, b: Array, width: float) -> tuple[Array, Array]:
    """The polynomial smooth minimum of a and b, and its weight h = ∂/∂a (1 - h = ∂/∂b).

    smin = h a + (1 - h) b - width h (1 - h), h = clip(1/2 + (b - a) / (2 width), 0, 1): equal
    to min(a, b) where |a - b| >= width, below it by at most width / 4, and continuously
    differentiable.
    """
    weight = jnp.minimum(jnp.maximum(0.5 + (b - a) / (2.0 * width), 0.0), 1.0)
    return weight * a + (1.0 - weight) * b - width * weight * (1.0 - weight), weight


def _smooth_clearance(
    x: Array,
    y: Array,
    centers: _Centers,
    radius: ArrayLike,
    clearance_min: float,
    smoothing: float,
) -> tuple[Array, Array, Array]:
    """d_τ(p) and its gradient ∂d_τ/∂p (as x and y): the smooth minimum of the two smallest
    clearances.

    One pass over the obstacles keeps the nearest and the second-nearest (strict comparisons,
    as in `nearest_obstacle`); their clearances |p - o|^2 - r^2 are blended with the polynomial
    smooth minimum and the clip at d_min is the same blend's smooth maximum, -smin(-d, -d_min).
    Blending the two smallest is continuous because the two smallest values are, and equals a
    blend of all obstacles wherever at most two clearances lie within τ of each other. Only
    multiplications and comparisons, cheaper than a fold of the blend over every obstacle or a
    log-sum-exp softmin (docs/performance.md).
    """
    # Pick the two centres from values without gradient and recompute the clearances from them,
    # so that the backward pass runs through two obstacles, not through the selection chain
    # (selecting the offsets themselves made value and gradient slower). Scalar components
    # rather than (m, 2) arrays: under vmap XLA fuses the pass into one loop.
    fixed_x, fixed_y = jax.lax.stop_gradient(x), jax.lax.stop_gradient(y)

    _, pairs = centers
    dtype = x.dtype

    def squared(i: int) -> Array:
        dx, dy = fixed_x - pairs[i][0], fixed_y - pairs[i][1]
        return dx * dx + dy * dy

    def select(predicate: Array, on_true: Any, on_false: Any) -> Array:
        return _select(predicate, on_true, on_false, dtype)

    def index(i: int) -> Array:
        return jnp.full((), i, jnp.int32)

    best, nearest_index = squared(0), index(0)
    if len(pairs) == 1:
        second, second_index = best, nearest_index
    else:
        second, second_index = squared(1), index(1)
        swap = second < best
        best, second = select(swap, second, best), select(swap, best, second)
        nearest_index, second_index = _select(swap, 1, 0, jnp.int32), _select(swap, 0, 1, jnp.int32)
    for i in range(2, len(pairs)):
        distance = squared(i)
        first = distance < best
        runner_up = distance < second
        second = select(first, best, select(runner_up, distance, second))
        second_index = _select(
            first, nearest_index, _select(runner_up, i, second_index, jnp.int32), jnp.int32
        )
        best = select(first, distance, best)
        nearest_index = _select(first, i, nearest_index, jnp.int32)
    (bx, by), (sx, sy) = _centers_at([nearest_index, second_index], centers, dtype)
    radius_squared = jnp.asarray(radius, dtype=x.dtype) ** 2
    nearest_x, nearest_y = x - bx, y - by
    nearest = nearest_x * nearest_x + nearest_y * nearest_y - radius_squared
    if len(pairs) > 1:
        second_x, second_y = x - sx, y - sy
        runner_up_clearance = second_x * second_x + second_y * second_y - radius_squared
        nearest, weight = _blend(nearest, runner_up_clearance, smoothing)
        gradient_x = 2.0 * (weight * nearest_x + (1.0 - weight) * second_x)
        gradient_y = 2.0 * (weight * nearest_y + (1.0 - weight) * second_y)
    else:
        gradient_x, gradient_y = 2.0 * nearest_x, 2.0 * nearest_y
    negated, weight = _blend(-nearest, jnp.asarray(-clearance_min, x.dtype), smoothing)
    return -negated, weight * gradient_x, weight * gradient_y


def _check_smoothing(smoothing: float) -> None:
    if not smoothing >= 0:
        raise ValueError(f"smoothing must be >= 0 (0 for the exact function), got {smoothing!r}")


def navigation_value(
    position: Vector, centers: Float[ArrayLike, "m 2"], radius: float, **field: Any
) -> Float[Array, ""]:
    """V(p) = attraction |p - goal|^2 + barrier / max(min_i |p - o_i|^2 - r^2, clearance_min).

    The field's other parameters (`goal`, `attraction`, `barrier`, `clearance_min`,
    `smoothing`) are those of `navigation_value_and_gradient`, with its defaults.

    Example:
        >>> import jax.numpy as jnp
        >>> float(navigation_value(jnp.array([1.0, 0.0]), jnp.array([[3.0, 0.0]]), 1.0))
        2.0166...
    """
    return navigation_value_and_gradient(position, centers, radius, **field)[0]


def navigation_value_and_gradient(
    position: Vector,
    centers: Float[ArrayLike, "m 2"],
    radius: float,
    goal: Float[ArrayLike, "2"] | tuple[float, float] = (0.0, 0.0),
    attraction: float = 2.0,
    barrier: float = 0.05,
    clearance_min: float = 0.005,
    smoothing: float = 0.0,
) -> tuple[Float[Array, ""], Vector]:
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
    x, y = _entries.vector(position, 2, "position")
    goal_x, goal_y = _entries.vector(jnp.asarray(goal, dtype=x.dtype), 2, "goal")
    obstacles = _check_centers(centers, x.dtype)
    to_goal_x, to_goal_y = x - goal_x, y - goal_y
    attracting = attraction * (to_goal_x * to_goal_x + to_goal_y * to_goal_y)
    if smoothing > 0:
        clearance, slope_x, slope_y = _smooth_clearance(
            x, y, obstacles, radius, clearance_min, smoothing
        )
        barrier_slope = -barrier / (clearance * clearance)
    else:
        clearance, offset_x, offset_y, clipped = _nearest(x, y, obstacles, radius, clearance_min)
        barrier_slope = _select(clipped, 0.0, -barrier / (clearance * clearance), x.dtype)
        slope_x, slope_y = 2.0 * offset_x, 2.0 * offset_y
    value = attracting + barrier / clearance
    gradient = [
        2.0 * attraction * to_goal_x + barrier_slope * slope_x,
        2.0 * attraction * to_goal_y + barrier_slope * slope_y,
    ]
    return value, _entries.pack(position, gradient)


def navigation_gradient(
    position: Vector, centers: Float[ArrayLike, "m 2"], radius: float, **field: Any
) -> Vector:
    """∇V(p), in the form of `position`; the field as in `navigation_value_and_gradient`.

    Example:
        >>> import jax.numpy as jnp
        >>> navigation_gradient(jnp.array([1.0, 0.0]), jnp.array([[5.0, 5.0]]), 0.1).shape
        (2,)
    """
    return navigation_value_and_gradient(position, centers, radius, **field)[1]
