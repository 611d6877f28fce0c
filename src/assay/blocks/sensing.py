"""Sensors: squared ranges to beacons and a compass (heading), composable into one model.

A sensor is a function of the state returning a vector. `compose` concatenates sensors into one
vector-valued measurement function, so that an EKF can take its Jacobian as one small matrix
(`jax.jacfwd` of a vector function) rather than of many scalars.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = [
    "compass",
    "compass_jacobian",
    "compose",
    "squared_range_jacobian",
    "squared_ranges",
]

Sensor = Callable[[Array], Array]


def _check_beacons(beacons: Array) -> Array:
    beacons = jnp.asarray(beacons)
    if beacons.ndim != 2 or beacons.shape[1] != 2:
        raise ValueError(f"beacons must have shape (m, 2), got {beacons.shape}")
    return beacons


def squared_ranges(state: Float[Array, " n"], beacons: Float[Array, "m 2"]) -> Float[Array, " m"]:
    """Squared distances |p - b_i|^2 from the position p = state[:2] to each beacon b_i.

    Example:
        >>> import jax.numpy as jnp
        >>> squared_ranges(jnp.array([1.0, 0.0, 0.3]), jnp.array([[0.0, 0.0], [1.0, 2.0]]))
        Array([1., 4.], dtype=float64)
    """
    beacons = _check_beacons(beacons)
    offset = state[None, :2] - beacons
    return jnp.sum(offset * offset, axis=-1)


def squared_range_jacobian(
    state: Float[Array, " n"], beacons: Float[Array, "m 2"]
) -> Float[Array, "m n"]:
    """∂|p - b_i|^2/∂state: rows 2 (p - b_i) in the position columns, 0 elsewhere.

    Example:
        >>> import jax.numpy as jnp
        >>> squared_range_jacobian(jnp.array([1.0, 0.0, 0.3]), jnp.array([[0.0, 0.0]]))
        Array([[2., 0., 0.]], dtype=float64)
    """
    beacons = _check_beacons(beacons)
    position_part = 2.0 * (state[None, :2] - beacons)
    rest = jnp.zeros((beacons.shape[0], state.shape[0] - 2), dtype=position_part.dtype)
    return jnp.concatenate([position_part, rest], axis=1)


def compass(state: Float[Array, " n"], index: int = 2) -> Float[Array, "1"]:
    """The heading state[index] as a one-element measurement vector.

    Example:
        >>> import jax.numpy as jnp
        >>> compass(jnp.array([1.0, 0.0, 0.3]))
        Array([0.3], dtype=float64)
    """
    if not 0 <= index < state.shape[0]:
        raise ValueError(f"compass index {index} is outside a state of shape {state.shape}")
    return state[index : index + 1]


def compass_jacobian(state: Float[Array, " n"], index: int = 2) -> Float[Array, "1 n"]:
    """∂compass/∂state: a one-hot row at `index`.

    Example:
        >>> import jax.numpy as jnp
        >>> compass_jacobian(jnp.zeros(3))
        Array([[0., 0., 1.]], dtype=float64)
    """
    if not 0 <= index < state.shape[0]:
        raise ValueError(f"compass index {index} is outside a state of shape {state.shape}")
    return jnp.eye(state.shape[0], dtype=state.dtype)[index : index + 1]


def compose(*sensors: Sensor) -> Sensor:
    """One measurement function returning the concatenated outputs of `sensors`, in order.

    Example:
        >>> import jax.numpy as jnp
        >>> beacons = jnp.array([[0.0, 0.0]])
        >>> h = compose(compass, lambda q: squared_ranges(q, beacons))
        >>> h(jnp.array([1.0, 0.0, 0.3]))
        Array([0.3, 1. ], dtype=float64)
    """
    if not sensors:
        raise ValueError("compose needs at least one sensor function, got none")
    for sensor in sensors:
        if not callable(sensor):
            raise ValueError(f"every sensor must be a function of the state, got {sensor!r}")

    def measure(state: Array) -> Array:
        return jnp.concatenate([jnp.atleast_1d(sensor(state)) for sensor in sensors])

    return measure
