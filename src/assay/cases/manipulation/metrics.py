"""What a push is scored by: the squared error of the final box pose (the cost) and the
position and heading errors (the metrics), each a function of one push's `PushTrace`."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from assay.cases.manipulation.model import PushTrace

__all__ = ["cost", "heading_error", "position_error"]


def cost(trace: PushTrace) -> Float[Array, ""]:
    """(x - x_d)^2 + (y - y_d)^2 + (θ - θ_d)^2 at the final box pose.

    Example:
        >>> trace = PushTrace.at_rest([0.3, 0.4, 0.1])
        >>> round(float(cost(trace)), 6)
        0.26
    """
    error = trace.box[-1] - trace.target
    return jnp.sum(error * error)


def position_error(trace: PushTrace) -> Float[Array, ""]:
    """Distance (m) between the final and desired box positions.

    Example:
        >>> trace = PushTrace.at_rest([0.3, 0.4, 0.1])
        >>> round(float(position_error(trace)), 6)
        0.5
    """
    error = trace.box[-1, :2] - trace.target[:2]
    squared = jnp.sum(error * error)
    return jnp.where(squared > 0, jnp.sqrt(jnp.where(squared > 0, squared, 1.0)), 0.0)


def heading_error(trace: PushTrace) -> Float[Array, ""]:
    """|θ - θ_d| (rad) at the final box pose.

    Example:
        >>> trace = PushTrace.at_rest([0.3, 0.4, -0.1])
        >>> round(float(heading_error(trace)), 6)
        0.1
    """
    return jnp.abs(trace.box[-1, 2] - trace.target[2])
