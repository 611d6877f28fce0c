"""Maxima from a CSV file: one column of numbers, checked for what a GEV fit needs.

`assay fit-gev FILE` reads its data with `read_maxima_csv`; so can a script that fits maxima
recorded elsewhere (`assay.fit_gev(read_maxima_csv("maxima.csv"), "mle")`).
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence

import numpy as np
from jaxtyping import Float

__all__ = ["MINIMUM_VALUES", "read_maxima_csv"]

MINIMUM_VALUES = 10
"""The fewest values `read_maxima_csv` accepts, as `fit_gev` does."""


def read_maxima_csv(
    path: str | os.PathLike[str], column: str | None = None, *, negate: bool = False
) -> Float[np.ndarray, " n"]:
    """The numbers of one column of a CSV file with a header row; empty cells are skipped.

    Rows are counted as data rows from 1 (the first row under the header), blank lines
    included, as a spreadsheet shows them below its header row; an error names the rows that
    are wrong that way.

    Args:
        path: the CSV file; blank lines above its header are skipped.
        column: the column's name in the header; `None` takes the only column (an error when
            there are several).
        negate: return the negated values (minima fitted as maxima).

    Returns:
        The column's values in file order, as float64.

    Raises:
        ValueError: the file is missing, unreadable or not CSV; it has no data rows, no such
            column or several columns and none chosen; a cell is not a number, or NaN or
            infinite; fewer than `MINIMUM_VALUES` values; or all values are equal (a GEV
            cannot be fitted).

    Example:
        >>> import tempfile
        >>> from pathlib import Path
        >>> path = Path(tempfile.mkdtemp()) / "maxima.csv"
        >>> _ = path.write_text("run,max\\n" + "".join(f"{i},{i * 0.5}\\n" for i in range(12)))
        >>> read_maxima_csv(path, "max")[:3]
        array([0. , 0.5, 1. ])
    """
    try:
        with open(path, newline="") as file:
            table = list(csv.reader(file))
    except FileNotFoundError:
        raise ValueError(f"{path} does not exist") from None
    except (UnicodeDecodeError, csv.Error) as error:
        raise ValueError(f"{path} is not a CSV file: {error}") from None
    except OSError as error:
        raise ValueError(f"cannot read {path}: {error.strerror or error}") from None
    while table and not table[0]:
        table.pop(0)  # blank lines above the header
    header, data = (table[0], table[1:]) if table else ([], [])
    if not any(data):
        raise ValueError(f"{path} has no data rows under a header")
    if column is None:
        if len(header) != 1:
            raise ValueError(f"{path} has columns {header}: choose one with --column")
        column = header[0]
    if column not in header:
        raise ValueError(f"{path} has no column {column!r}; its columns are {header}")
    index = header.index(column)
    values, not_numbers, nonfinite = [], [], []
    for number, row in enumerate(data, start=1):
        text = row[index].strip() if index < len(row) else ""
        if not text:
            continue
        try:
            value = float(text)
        except ValueError:
            not_numbers.append((number, text))
            continue
        if not math.isfinite(value):
            nonfinite.append(number)
        values.append(value)
    counted = "data rows counted from 1 under the header"
    if not_numbers:
        numbers = [number for number, _ in not_numbers]
        verb = "is" if len(numbers) == 1 else "are"
        raise ValueError(
            f"{path}: {_rows(numbers)} of column {column!r} {verb} not numbers "
            f"(first: {not_numbers[0][1]!r}; {counted})"
        )
    if nonfinite:
        verb = "is" if len(nonfinite) == 1 else "are"
        raise ValueError(
            f"{path}: {_rows(nonfinite)} of column {column!r} {verb} NaN or infinite "
            f"({counted}); a GEV is fitted to finite maxima only"
        )
    if len(values) < MINIMUM_VALUES:
        raise ValueError(
            f"column {column!r} of {path} has {len(values)} values; at least "
            f"{MINIMUM_VALUES} needed"
        )
    array = np.array(values, dtype=np.float64)
    if np.ptp(array) == 0:
        raise ValueError(f"column {column!r} of {path} is constant; a GEV cannot be fitted")
    return -array if negate else array


def _rows(numbers: Sequence[int]) -> str:
    """`row 3` or `rows 3, 17`: at most ten listed, then how many more.

    Example:
        >>> _rows([3]), _rows(list(range(1, 13)))
        ('row 3', 'rows 1, 2, 3, 4, 5, 6, 7, 8, 9, 10 and 2 more')
    """
    listed = ", ".join(str(number) for number in numbers[:10])
    more = f" and {len(numbers) - 10} more" if len(numbers) > 10 else ""
    return f"{'row' if len(numbers) == 1 else 'rows'} {listed}{more}"
