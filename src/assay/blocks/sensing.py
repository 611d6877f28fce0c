"""Sensors: squared ranges to beacons and a compass (heading), composable into one model.

A sensor is a function of the state returning a vector, as an array or as a tuple of scalar
entries like the state it is given (`assay.blocks.entries`). `compose` concatenates sensors into one
vector-valued measurement function, so that an EKF can take its Jacobian as one small matrix
(`jax.jacfwd` of a vector function) rather than of many scalars.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from assay.blocks import entries as _entries
from assay.blocks.entries import Matrix, Vector

__all__ = [
    "compass",
    "compass_jacobian",
    "compose",
    "squared_range_jacobian",
    "squared_ranges",
]

Sensor = Callable[[Vector], Vector]
Beacons = Float[ArrayLike, "m 2"] | Sequence[Sequence[Array]]
"""Beacon positions: an (m, 2) array or a sequence of m (x, y) pairs."""


def _beacon_entries(beacons: Any) -> list[tuple[Array, Array]]:
    """The (x, y) of each beacon, given as an (m, 2) array or as a sequence of (x, y) pairs."""
    if _entries.is_entries(beacons):
        pairs = [tuple(_entries.vector(b, 2, "each beacon")) for b in beacons]
        return [(x, y) for x, y in pairs]
    beacons = jnp.asarray(beacons)
    if beacons.ndim != 2 or beacons.shape[1] != 2:
        raise ValueError(f"beacons must have shape (m, 2), got {beacons.shape}")
    return [(beacons[i, 0], beacons[i, 1]) for i in range(beacons.shape[0])]


def _position(state: Vector, name: str) -> tuple[list[Array], int]:
    n = _entries.length(state, name)
    if n < 2:
        raise ValueError(f"{name} must hold a position [x, y, ...], got {n} entries")
    return _entries.vector(state, n, name), n


def squared_ranges(state: Vector, beacons: Beacons) -> Vector:
    """Squared distances |p - b_i|^2 from the position p = state[:2] to each beacon b_i.

    Example:
        >>> import jax.numpy as jnp
        >>> squared_ranges(jnp.array([1.0, 0.0, 0.3]), jnp.array([[0.0, 0.0], [1.0, 2.0]]))
        Array([1., 4.], dtype=float64)
    """
    (x, y, *_), _ = _position(state, "the state")
    ranges = []
    for bx, by in _beacon_entries(beacons):
        dx, dy = x - bx, y - by
        ranges.append(dx * dx + dy * dy)
    return _entries.pack(state, ranges)


def squared_range_jacobian(state: Vector, beacons: Beacons) -> Matrix:
    """∂|p - b_i|^2/∂state: rows 2 (p - b_i) in the position columns, 0 elsewhere.

    Example:
        >>> import jax.numpy as jnp
        >>> squared_range_jacobian(jnp.array([1.0, 0.0, 0.3]), jnp.array([[0.0, 0.0]]))
        Array([[2., 0., 0.]], dtype=float64)
    """
    (x, y, *_), n = _position(state, "the state")
    rows = []
    for bx, by in _beacon_entries(beacons):
        dx, dy = 2.0 * (x - bx), 2.0 * (y - by)
        rows.append([dx, dy] + [jnp.zeros_like(dx)] * (n - 2))
    return _entries.pack_matrix(state, rows)


def _check_index(state: Vector, index: int) -> int:
    n = _entries.length(state, "the state")
    if not 0 <= index < n:
        raise ValueError(f"compass index {index} is outside a state of {n} entries")
    return n


def compass(state: Vector, index: int = 2) -> Vector:
    """The heading state[index] as a one-element measurement vector.

    Example:
        >>> import jax.numpy as jnp
        >>> compass(jnp.array([1.0, 0.0, 0.3]))
        Array([0.3], dtype=float64)
    """
    n = _check_index(state, index)
    return _entries.pack(state, [_entries.vector(state, n, "the state")[index]])


def compass_jacobian(state: Vector, index: int = 2) -> Matrix:
    """∂compass/∂state: a one-hot row at `index`.

    Example:
        >>> import jax.numpy as jnp
        >>> compass_jacobian(jnp.zeros(3))
        Array([[0., 0., 1.]], dtype=float64)
    """
    n = _check_index(state, index)
    entries = _entries.vector(state, n, "the state")
    row = [jnp.ones_like(e) if j == index else jnp.zeros_like(e) for j, e in enumerate(entries)]
    return _entries.pack_matrix(state, [row])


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

    def measure(state: Vector) -> Vector:
        return _entries.concatenate([sensor(state) for sensor in sensors])

    return measure
