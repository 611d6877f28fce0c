"""Vectors and small matrices as arrays or as tuples of their scalar entries.

Every block accepts a state either as an array or as a tuple of its scalar entries (a matrix as
a tuple of row tuples) and returns the same kind. The tuple form is what fast batched simulators
carry through `jax.lax.scan`: under `vmap` each entry becomes one contiguous vector over the
batch, and XLA:CPU fuses a step into elementwise loops, where (batch, 3) arrays became small
strided reductions. With `trig.sincos`, the tuple form made the AGV simulation faster forward
and in value and gradient (docs/performance.md has the figures).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, TypeGuard, cast

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

__all__ = [
    "Entries",
    "Matrix",
    "Vector",
    "as_array",
    "concatenate",
    "dot",
    "is_entries",
    "length",
    "matrix",
    "pack",
    "pack_matrix",
    "vector",
]

Entries = tuple[Array, ...]
"""A vector as the tuple of its scalar entries."""
Vector = Array | Entries
"""A vector as an array of shape (n,) or as the tuple of its n scalar entries."""
Matrix = Array | tuple[Entries, ...]
"""A matrix as an array of shape (n, m) or as a tuple of n row tuples of m scalars."""


def is_entries(value: Any) -> TypeGuard[tuple[Any, ...] | list[Any]]:
    """Whether `value` is in the tuple form (a tuple or list of scalars, or of rows).

    Example:
        >>> import jax.numpy as jnp
        >>> is_entries((jnp.zeros(()), jnp.ones(()))), is_entries(jnp.zeros(2))
        (True, False)
    """
    return isinstance(value, tuple | list)


def length(value: Any, name: str) -> int:
    """The number of entries of a vector given as an array of shape (n,) or as a tuple.

    Example:
        >>> import jax.numpy as jnp
        >>> length(jnp.zeros(3), "state"), length((1.0, 2.0), "state")
        (3, 2)
    """
    if is_entries(value):
        return len(value)
    shape = jnp.shape(value)
    if len(shape) != 1:
        raise ValueError(f"{name} must be a vector of shape (n,), got shape {shape}")
    return shape[0]


def concatenate(parts: Sequence[Any]) -> Any:
    """Vectors joined end to end, in the form of the first (tuples stay tuples).

    Example:
        >>> import jax.numpy as jnp
        >>> concatenate([jnp.zeros(1), jnp.ones(2)])
        Array([0., 1., 1.], dtype=float64)
    """
    if is_entries(parts[0]):
        return tuple(entry for part in parts for entry in part)
    return jnp.concatenate([jnp.atleast_1d(jnp.asarray(part)) for part in parts])


def vector(value: Any, size: int, name: str, dtype: Any = None) -> list[Array]:
    """The `size` entries of a vector given as an array of shape (size,) or as a tuple, cast to
    `dtype` unless it is None.

    Example:
        >>> import jax.numpy as jnp
        >>> [float(e) for e in vector(jnp.array([1.0, 2.0]), 2, "v")]
        [1.0, 2.0]
    """
    if is_entries(value):
        if len(value) != size:
            raise ValueError(f"{name} must have {size} entries, got {len(value)}")
        return [jnp.asarray(entry, dtype) for entry in value]
    if np.shape(value) != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {np.shape(value)}")
    if isinstance(value, np.ndarray):
        # Constants are split in NumPy, so that tracing records no indexing operations.
        return [jnp.asarray(value[i], dtype) for i in range(size)]
    value = jnp.asarray(value, dtype)
    return [value[i] for i in range(size)]


def matrix(value: Any, rows: int, columns: int, name: str, dtype: Any = None) -> list[list[Array]]:
    """The entries of a (rows, columns) matrix given as an array or as a tuple of row tuples,
    cast to `dtype` unless it is None.

    Example:
        >>> import jax.numpy as jnp
        >>> float(matrix(jnp.eye(2), 2, 2, "M")[1][1])
        1.0
    """
    if is_entries(value):
        if len(value) != rows or any(len(row) != columns for row in value):
            raise ValueError(f"{name} must have {rows} rows of {columns} entries")
        return [[jnp.asarray(entry, dtype) for entry in row] for row in value]
    if np.shape(value) != (rows, columns):
        raise ValueError(f"{name} must have shape ({rows}, {columns}), got {np.shape(value)}")
    if isinstance(value, np.ndarray):
        return [[jnp.asarray(value[i, j], dtype) for j in range(columns)] for i in range(rows)]
    value = jnp.asarray(value, dtype)
    return [[value[i, j] for j in range(columns)] for i in range(rows)]


def pack(like: Any, entries: Sequence[ArrayLike]) -> Any:
    """`entries` in the form of `like`: a tuple if `like` is one, else a stacked array.

    Example:
        >>> import jax.numpy as jnp
        >>> pack(jnp.zeros(2), [jnp.ones(()), jnp.zeros(())])
        Array([1., 0.], dtype=float64)
    """
    if is_entries(like):
        return tuple(entries)
    return jnp.stack([jnp.asarray(entry) for entry in entries])


def pack_matrix(like: Any, rows: Sequence[Sequence[ArrayLike]]) -> Any:
    """A matrix from its rows in the form of `like` (a tuple of row tuples, or an array).

    Example:
        >>> import jax.numpy as jnp
        >>> one, zero = jnp.array(1.0), jnp.array(0.0)
        >>> pack_matrix(jnp.zeros(2), [[one, zero], [zero, one]]).shape
        (2, 2)
    """
    if is_entries(like):
        return tuple(tuple(row) for row in rows)
    return jnp.stack([jnp.stack([jnp.asarray(entry) for entry in row]) for row in rows])


def as_array(value: Vector | Matrix) -> Array:
    """A vector or matrix in either form as an array.

    Example:
        >>> import jax.numpy as jnp
        >>> as_array((jnp.array(1.0), jnp.array(2.0)))
        Array([1., 2.], dtype=float64)
    """
    if is_entries(value):
        return jnp.asarray(cast(Any, value))
    return cast(Array, value)


def dot(a: Sequence[Array], b: Sequence[Array]) -> Array:
    """The sum of products of two equally long sequences of scalars, written out.

    Example:
        >>> import jax.numpy as jnp
        >>> float(dot([jnp.array(1.0), jnp.array(2.0)], [jnp.array(3.0), jnp.array(4.0)]))
        11.0
    """
    total = a[0] * b[0]
    for x, y in zip(a[1:], b[1:], strict=True):
        total = total + x * y
    return total
