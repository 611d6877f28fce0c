"""How messages and reports quote a problem's values: a design's entries by name, one draw of
the exogenous parameters, a pytree path, the entries that break a bound, a short list of names.

`assay.problem` re-exports the public ones (`format_entries`, `format_draw`, `path_name`).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from typing import Any

import jax
import numpy as np

__all__ = ["bound_rows", "format_draw", "format_entries", "listing", "path_name"]


def _format_number(value: Any) -> str:
    return f"{float(value):.6g}"


def _format_array(value: Any) -> str:
    """A number to 6 significant digits, a small array in full (4 digits), a large one by range."""
    array = np.asarray(value, dtype=np.float64)
    if array.ndim == 0:
        return _format_number(array)
    if array.size <= 6:
        return np.array2string(array, separator=", ", formatter={"float_kind": "{:.4g}".format})
    finite = array[np.isfinite(array)]
    text = f"array of shape {array.shape}"
    if finite.size:
        text += f" in [{finite.min():.4g}, {finite.max():.4g}]"
    if finite.size < array.size:
        text += f" with {array.size - finite.size} non-finite entries"
    return text


def format_entries(names: Sequence[str], values: Any, limit: int = 12) -> str:
    """`name=value` for each entry (6 significant digits), the first `limit` of them.

    This is how errors and reports quote a flat design: by each entry's name
    (`DesignProblem.entry_names`), never by its flat position.

    Example:
        >>> format_entries(["kp", "kd"], [10.0, 0.123456789])
        'kp=10, kd=0.123457'
        >>> format_entries(["a", "b", "c"], [1.0, 2.0, 3.0], limit=2)
        'a=1, b=2, ... (3 entries in all)'
    """
    values = np.ravel(np.asarray(values, dtype=np.float64))
    pairs = [f"{name}={_format_number(v)}" for name, v in zip(names, values[:limit], strict=False)]
    if len(values) > limit:
        pairs.append(f"... ({len(values)} entries in all)")
    return ", ".join(pairs)


def format_draw(phis: Mapping[str, Any], index: int, names: Collection[str] | None = None) -> str:
    """The exogenous values of draw `index` of a batch, `name=value` in sorted name order.

    A scalar shows 6 significant digits, an array of up to 6 entries its entries, a larger one
    its shape and range. `names` restricts the names shown (say, to the varying ones).

    Example:
        >>> phis = {"mass": jnp.array([1.0, 2.5]), "offset": jnp.array([[0.0, 1.0], [2.0, 3.0]])}
        >>> format_draw(phis, 1)
        'mass=2.5, offset=[2, 3]'
    """
    shown = sorted(phis if names is None else (n for n in phis if n in names))
    return ", ".join(f"{name}={_format_array(np.asarray(phis[name][index]))}" for name in shown)


def bound_rows(names: Sequence[str], where: np.ndarray, columns: Mapping[str, np.ndarray]) -> str:
    """`name (label value, ...)` for the first 12 entries `where`, for the bounds' errors.

    Example:
        >>> bound_rows(["kp", "kd"], np.array([1]), {"lower": np.array([0.0, 2.0])})
        'kd (lower 2)'
    """
    rows = []
    for i in where[:12]:
        values = ", ".join(f"{label} {_format_number(c[i])}" for label, c in columns.items())
        rows.append(f"{names[i]} ({values})")
    if where.size > 12:
        rows.append(f"... ({where.size} entries in all)")
    return ", ".join(rows)


def path_name(path: tuple[Any, ...]) -> str:
    """A pytree path as `a.b[1]` (dict keys and attributes joined by dots, indices in brackets).

    Example:
        >>> path, _ = jax.tree_util.tree_flatten_with_path({"planner": {"w": [0.0, 1.0]}})[0][1]
        >>> path_name(path)
        'planner.w[1]'
    """
    text = ""
    for part in path:
        if isinstance(part, jax.tree_util.SequenceKey):
            text += f"[{part.idx}]"
        elif isinstance(part, jax.tree_util.DictKey):
            text += f".{part.key}" if text else str(part.key)
        elif isinstance(part, jax.tree_util.GetAttrKey):
            text += f".{part.name}" if text else part.name
        else:
            text += str(part)
    return text


def listing(items: list[str], limit: int = 8) -> str:
    """The first `limit` items in brackets, `...` marking that there are more.

    Example:
        >>> listing(["a", "b", "c"], limit=2)
        '[a, b, ...]'
    """
    shown = ", ".join(items[:limit])
    return f"[{shown}{', ...' if len(items) > limit else ''}]"
