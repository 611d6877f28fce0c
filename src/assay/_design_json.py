"""A design's values in JSON: whether a value is a number (`is_number`), a number or nested
lists of numbers as an array (`number_list`), and a design pytree's nested form matched, key by
key and shape by shape, to a problem's design (`nested_values`). `assay.design_file` reads the
copies of a design file, and files written by older versions of assay, with them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import jax
import numpy as np

if TYPE_CHECKING:
    from assay.problem import DesignProblem

__all__ = ["is_number", "nested_values", "number_list"]


def nested_values(value: Any, problem: DesignProblem) -> np.ndarray:
    """The flat values of a design's nested JSON form, matched to the problem's structure.

    Raises:
        ValueError: a key or an item of the problem's design is missing, a leaf has another
            shape, or the value holds other numbers (or anything other than numbers) besides.

    Example:
        >>> nested_values([0.25], toy_problem)
        array([0.25])
        >>> nested_values([0.25, 1.0], toy_problem)
        Traceback (most recent call last):
            ...
        ValueError: the design has shape (2,), this problem's design (1,)
    """
    leaves = []
    for path, leaf in jax.tree_util.tree_flatten_with_path(problem.design)[0]:
        node = value
        for depth, key in enumerate(path):
            node = _child(node, key, jax.tree_util.keystr(path[:depth]) or "the design")
        where = jax.tree_util.keystr(path) or "the design"
        array = number_list(node)
        if array is None:
            raise ValueError(f"{where} is not a number or a list of numbers")
        if array.shape != np.shape(leaf):
            raise ValueError(
                f"{where} has shape {array.shape}, this problem's design {np.shape(leaf)}"
            )
        leaves.append(array.ravel())
    flat = np.concatenate(leaves)
    total = _count_numbers(value)
    if total != flat.size:
        held = f"{total} numbers" if total >= 0 else "something other than numbers"
        raise ValueError(f"the design holds {held}, this problem's design {flat.size} numbers")
    return flat


def _child(node: Any, key: Any, where: str) -> Any:
    if isinstance(key, jax.tree_util.SequenceKey):
        if isinstance(node, list) and key.idx < len(node):
            return node[key.idx]
        raise ValueError(f"{where} has no item {key.idx}")
    name = key.key if isinstance(key, jax.tree_util.DictKey) else getattr(key, "name", key)
    if isinstance(node, Mapping) and str(name) in node:
        return node[str(name)]
    found = sorted(node) if isinstance(node, Mapping) else type(node).__name__
    raise ValueError(f"{where} has no key {str(name)!r} (it has {found})")


def is_number(value: Any) -> bool:
    """Whether a JSON value is a number (an int or a float, not a bool).

    Example:
        >>> is_number(1), is_number(2.5), is_number(True), is_number("1")
        (True, True, False, False)
    """
    return isinstance(value, int | float) and not isinstance(value, bool)


def number_list(value: Any) -> np.ndarray | None:
    """`value` (a number or nested lists of numbers) as a float64 array, `None` if it is not.

    Example:
        >>> number_list([[1, 2], [3, 4.5]])
        array([[1. , 2. ],
               [3. , 4.5]])
        >>> number_list([1, [2, 3]]) is None, number_list({"a": 1}) is None
        (True, True)
    """
    if _count_numbers(value, allow_mappings=False) < 0:
        return None
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):  # ragged lists
        return None


def _count_numbers(value: Any, allow_mappings: bool = True) -> int:
    """The numbers in a JSON value; -1 if it holds anything else."""
    if is_number(value):
        return 1
    if isinstance(value, list) or (allow_mappings and isinstance(value, Mapping)):
        total = 0
        for item in value.values() if isinstance(value, Mapping) else value:
            count = _count_numbers(item, allow_mappings)
            if count < 0:
                return -1
            total += count
        return total
    return -1
