"""What a design may be and how its bounds read: the check that a design is a pytree of float
arrays (`check_design`), and a problem's box bounds spread over the design's leaves
(`leaf_bounds`). `DesignProblem` calls both when it is built.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from assay._design_text import path_name
from assay._types import Design

__all__ = ["check_design", "leaf_bounds"]


def _is_scalar(value: Any) -> bool:
    """Whether a bound is one number (a Python or NumPy scalar, or a 0-d array)."""
    if isinstance(value, bool):
        return False
    if isinstance(value, int | float | np.generic):
        return True
    return isinstance(value, np.ndarray | jax.Array) and value.ndim == 0


def leaf_bounds(bound: Any, design: Design, fill: float, name: str) -> list[np.ndarray]:
    """One float64 array per design leaf, `fill` where the user gave no bound.

    `bound` is `None` (no bound), one number (the bound of every entry), or a pytree with the
    design's structure holding, per leaf, `None` or anything that broadcasts to the leaf.

    Example:
        >>> design = {"gains": jnp.zeros(2), "kd": jnp.array(0.0)}
        >>> leaf_bounds({"gains": 1.0, "kd": None}, design, np.inf, "upper")
        [array([1., 1.]), array(inf)]
    """
    paths_and_leaves = jax.tree_util.tree_flatten_with_path(design)[0]
    design_def = jax.tree_util.tree_structure(design)
    if bound is None:
        values: list[Any] = [None] * len(paths_and_leaves)
    elif _is_scalar(bound):
        values = [bound] * len(paths_and_leaves)
    else:
        try:
            # The bound's subtrees at the design's leaves (what tree_map hands its function);
            # PyTreeDef's stubs do not declare the method.
            values = design_def.flatten_up_to(bound)  # type: ignore[attr-defined]
        except (ValueError, TypeError) as error:
            raise ValueError(
                f"{name} must be one number (the bound of every entry) or have the same "
                f"structure as the design, {design_def}, with a bound or None per leaf: "
                f"{error}"
            ) from None
    result = []
    for (path, leaf), value in zip(paths_and_leaves, values, strict=True):
        if value is None:
            result.append(np.full(np.shape(leaf), fill))
            continue
        value = np.asarray(value, dtype=np.float64)
        leaf_name = path_name(path) or "the design"
        try:
            result.append(np.broadcast_to(value, np.shape(leaf)).copy())
        except ValueError:
            raise ValueError(
                f"the {name} bound of {leaf_name} has shape {value.shape}, which does not "
                f"broadcast to the leaf's shape {np.shape(leaf)}"
            ) from None
        if np.isnan(result[-1]).any():
            raise ValueError(
                f"the {name} bound of {leaf_name} contains NaN; use -inf/inf or None for no bound"
            )
    return result


def check_design(design: Design) -> None:
    """Refuse a design that is not a non-empty pytree of float arrays, saying how to write it.

    Example:
        >>> check_design({"gains": jnp.array([1.0, 2.0])})
        >>> check_design({"gains": [1.0, 2.0]})  # doctest: +ELLIPSIS
        Traceback (most recent call last):
            ...
        ValueError: gains is a Python list (or tuple) of numbers, not an array: ...
    """
    paths_and_leaves = jax.tree_util.tree_flatten_with_path(design)[0]
    if not paths_and_leaves:
        raise ValueError("the design is empty: give a pytree with at least one float array")
    for path, leaf in paths_and_leaves:
        if (
            isinstance(leaf, int | float)
            and path
            and isinstance(path[-1], jax.tree_util.SequenceKey)
        ):
            # A list of numbers is a pytree of Python scalars, one leaf each, and the simulator
            # would get a list where it surely meant a vector.
            container = path_name(path[:-1]) or "the design"
            raise ValueError(
                f"{container} is a Python list (or tuple) of numbers, not an array: write it as "
                "jnp.array([...]) (jnp.array([1.0, 2.0]), not [1.0, 2.0]); a list of arrays "
                "is a valid design pytree"
            )
        array = np.asarray(leaf)
        if not np.issubdtype(array.dtype, np.floating):
            raise ValueError(
                f"every design leaf must be a float array, got dtype {array.dtype} for "
                f"{path_name(path) or 'the design'}; write integers as floats (1.0, not 1)"
            )
