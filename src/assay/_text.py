"""What assay's two small languages share: STL formulas (`assay.stl`) and risk measures
(`assay.risk`) read their numbers the same way and point at a parse error the same way."""

from __future__ import annotations

import math
import numbers

__all__ = ["parse_error", "real"]


def real(value: object, what: str) -> float:
    """`value` as a finite float, or a ValueError naming `what`.

    Example:
        >>> real(3, "a weight")
        3.0
        >>> real(float("nan"), "a weight")
        Traceback (most recent call last):
            ...
        ValueError: a weight must be finite, got nan
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{what} must be a real number, got {value!r} ({type(value).__name__})")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{what} must be finite, got {value!r}")
    return number


def parse_error(text: str, offset: int, expected: str, found: str) -> ValueError:
    """ "expected X at column C, found Y", with the line and a caret under the column.

    Example:
        >>> print(parse_error("mean +", 6, "a term", "the end"))
        expected a term at column 7, found the end:
            mean +
                  ^
    """
    start = text.rfind("\n", 0, offset) + 1
    end = text.find("\n", offset)
    line = text[start : None if end < 0 else end]
    column = offset - start + 1
    where = f"column {column}"
    if "\n" in text:
        where = f"line {text.count(chr(10), 0, offset) + 1}, {where}"
    return ValueError(
        f"expected {expected} at {where}, found {found}:\n    {line}\n    {' ' * (column - 1)}^"
    )
