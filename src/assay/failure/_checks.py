"""The checks every method of `assay.failure` makes: its numbers, its design, and that the
metric it counts failures of is finite on every draw.

`failure_probability` and `falsify` check their arguments with these before any simulation;
each method refuses a non-finite metric value with `check_finite`, naming the draw.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from assay._design_text import bound_rows
from assay._types import Design
from assay.problem import DesignProblem

__all__ = [
    "check_design",
    "check_finite",
    "confidence_level",
    "finite_number",
    "positive",
    "positive_integer",
]


def finite_number(value: Any, name: str, meaning: str) -> float:
    """`value` as a finite float, or a ValueError naming `name` and what it means.

    Example:
        >>> finite_number(2, "threshold", "a failure is a run above it")
        2.0
    """
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise ValueError(f"{name} must be a finite number ({meaning}), got {value!r}")
    if not np.isfinite(value):
        raise ValueError(f"{name} must be a finite number ({meaning}), got {value!r}")
    return float(value)


def positive(value: Any, name: str, meaning: str) -> float:
    """`value` as a finite positive float, or a ValueError naming `name`.

    Example:
        >>> positive(0.5, "scale", "a width")
        0.5
    """
    number = finite_number(value, name, meaning)
    if number <= 0:
        raise ValueError(f"{name} must be positive ({meaning}), got {value!r}")
    return number


def confidence_level(value: Any) -> float:
    """`value` as a confidence level in (0, 1), or a ValueError that says so.

    Example:
        >>> confidence_level(0.95)
        0.95
    """
    level = finite_number(value, "confidence", "a level in (0, 1), e.g. 0.95")
    if not 0.0 < level < 1.0:
        raise ValueError(f"confidence must be in (0, 1), e.g. 0.95; got {value!r}")
    return level


def positive_integer(value: Any, name: str) -> int:
    """`value` as a positive int, or a ValueError naming `name`.

    Example:
        >>> positive_integer(3, "chains")
        3
    """
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def check_design(problem: DesignProblem, design: Design) -> None:
    """A design of `problem`'s shape, finite and inside its bounds, or a ValueError.

    Example:
        >>> check_design(toy_problem, jnp.array([1.0]))
    """
    flat = np.asarray(problem.flatten(problem.unflatten(problem.flatten(design))), np.float64)
    names = problem.entry_names
    bad = np.flatnonzero(~np.isfinite(flat))
    if bad.size:
        raise ValueError(
            f"the design has non-finite entries at {', '.join(names[i] for i in bad[:12])}; "
            "pass a finite design"
        )
    lower, upper = problem.flat_bounds()
    outside = np.flatnonzero((flat < lower) | (flat > upper))
    if outside.size:
        raise ValueError(
            "the design is outside its bounds at "
            + bound_rows(names, outside, {"value": flat, "lower": lower, "upper": upper})
            + "; pass a design inside them"
        )


def check_finite(values: np.ndarray, metric: str, where: str) -> None:
    """Refuse metric `values` that are not all finite: a failure must be decidable.

    Args:
        values: the metric's values over some draws (any shape; the first bad one is named).
        metric: the metric's name.
        where: which draws these are and how they were drawn, e.g. "the pilot draws (from
            jax.random.fold_in(key, 0))".

    Example:
        >>> try:
        ...     check_finite(np.array([0.5, np.nan]), "cost", "the first level")
        ... except ValueError as error:
        ...     print(str(error).split(";")[0])
        metric 'cost' is not finite at draw 1 of the first level
    """
    bad = np.argwhere(~np.isfinite(values))
    if bad.size:
        first = tuple(int(i) for i in bad[0])
        draw = first[0] if len(first) == 1 else first
        raise ValueError(
            f"metric {metric!r} is not finite at draw {draw} of {where}; a failure must be "
            "decidable: make the metric finite on every draw"
        )
