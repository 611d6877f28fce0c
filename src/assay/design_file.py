"""Design files: `design.json`, one design of the problem it was written for, written
(`design_record`, `save_design`) and read back, checked to belong to the problem (`read_design`,
`load_design`):

    {
      "case": "agv", "options": {},
      "about": "...",
      "entries": {"k_p": 1.0303489228726974, "v_scale": 0.10297983846461953, ...},
      "flat": [1.0303489228726974, 0.10297983846461953, ...],
      "design": [1.0303489228726974, 0.10297983846461953, ...],
      "sha256": "3a3857c2...",
      "problem_fingerprint": {"digest": "...", "parts": {...}}
    }

`entries` is the design: each scalar entry under its name (`DesignProblem.entry_names`), in
exact float64 (JSON numbers are written as Python's `repr` writes them, which reads back to the
same float64). It is the one form assay reads, and the one to edit. `flat` (the entries in flat
order), `design` (the design pytree's nested form) and `sha256` (`assay.fingerprint.design_hash`)
are copies for other readers (the report, scripts): reading refuses a file whose copies disagree
with `entries` (one edited and not the other); a copy may be deleted. `problem_fingerprint`
(`assay.fingerprint.problem_fingerprint`) says which problem the design belongs to, and reading
checks it (`read_design`).

A file written before the fingerprint (with `flat`, `design`, `sha256`, `case` and `options`)
is read from its nested `design`, matched to the problem's design by key and shape, which `flat`
and `sha256` must agree with; a warning is logged, since nothing more ties it to the problem.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np

from assay._design_json import is_number, nested_values, number_list
from assay._design_text import listing
from assay._io import atomic_write_json
from assay._types import Design
from assay.fingerprint import (
    CODE_PARTS,
    design_hash,
    differing_parts,
    fingerprint_differences,
    problem_fingerprint,
    x64_hint,
)
from assay.problem import DesignProblem

__all__ = ["DesignFile", "design_record", "load_design", "read_design", "save_design"]

logger = logging.getLogger(__name__)

_ABOUT = (
    "'entries' is the design, by name, and what assay reads: edit it. 'flat', 'design' and "
    "'sha256' are copies for other readers, checked when the file is read (delete them after "
    "an edit, or make them agree). 'problem_fingerprint' ties the file to its problem."
)
_COPIES = ("flat", "design", "sha256")


def design_record(problem: DesignProblem, design: Design, case: str, options: dict) -> dict:
    """A JSON-ready record of a design: its entries by name, their copies, and its problem.

    Example:
        >>> record = design_record(toy_problem, jnp.array([0.25]), "toy", {})
        >>> record["entries"], record["flat"], record["design"]
        ({'theta[0]': 0.25}, [0.25], [0.25])
    """
    flat = np.asarray(problem.flatten(design), dtype=np.float64)
    return {
        "case": case,
        "options": options,
        "about": _ABOUT,
        "entries": dict(zip(problem.entry_names, flat.tolist(), strict=True)),
        "flat": flat.tolist(),
        "design": jax.tree_util.tree_map(lambda leaf: np.asarray(leaf).tolist(), design),
        "sha256": design_hash(problem, design),
        "problem_fingerprint": problem_fingerprint(problem),
    }


def save_design(path: Path, problem: DesignProblem, design: Design, case: str, options: dict):
    """Write `design.json` atomically (see the module for its format).

    Example:
        >>> save_design(tmp_path / "design.json", toy_problem, jnp.array([0.25]), "toy", {})
        >>> json.loads((tmp_path / "design.json").read_text())["entries"]
        {'theta[0]': 0.25}
    """
    atomic_write_json(path, design_record(problem, design, case, options))


@dataclasses.dataclass(frozen=True)
class DesignFile:
    """A design read from a design file, and what reading it found.

    Attributes:
        design: the design, in the problem's structure and dtypes.
        case: the case or spec the file says it was written for (`None` if it does not say).
        options: the options it was written with.
        checked: whether the file's problem fingerprint was checked against the problem
            (`False` for a file without one, such as one written by an older assay).
        code_changes: the differences in the problem's code that `allow_code_change=True`
            let through, in words (empty when there were none).
    """

    design: Design
    case: str | None
    options: Mapping[str, Any]
    checked: bool
    code_changes: tuple[str, ...] = ()


def read_design(
    path: str | Path, problem: DesignProblem, *, allow_code_change: bool = False
) -> DesignFile:
    """Read a design file written by `save_design` for `problem`, checking it belongs to it.

    The file's problem fingerprint must be the problem's. A file of another problem (its
    design's structure, its exogenous parameters, its frozen values or its metrics differ) is
    refused, saying what differs. A file whose problem differs only in its code (the simulator's,
    cost's, metrics', sampler's or constraints' source or captured values, or the bounds) is
    refused too, unless `allow_code_change=True`: the design is then read, the differences are
    logged as a warning and returned in `code_changes`, for the caller to record.

    Args:
        path: the design file (`design.json`).
        problem: the problem the design is for.
        allow_code_change: read a design although the problem's code changed since the file
            was written (for a change that leaves the design's meaning as it was).

    Returns:
        A `DesignFile`: the design and what reading found.

    Raises:
        ValueError: the file is missing or not a design file, belongs to another problem, or
            its copies (`flat`, `design`, `sha256`) disagree with its `entries`.

    Example:
        >>> save_design(tmp_path / "design.json", toy_problem, jnp.array([0.25]), "toy", {})
        >>> found = read_design(tmp_path / "design.json", toy_problem)
        >>> found.design, found.checked
        (Array([0.25], dtype=float64), True)
        >>> other = toy_problem.freeze(b=0.5)
        >>> read_design(tmp_path / "design.json", other)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: ... holds a design of another problem (written for 'toy'): frozen names: ...
    """
    path = Path(path)
    record = _read_record(path)
    case = record.get("case")
    options = record.get("options")
    options = dict(options) if isinstance(options, Mapping) else {}
    code_changes: tuple[str, ...] = ()
    if "entries" in record or "problem_fingerprint" in record:
        stored = record.get("problem_fingerprint")
        checked = stored is not None
        if checked:
            code_changes = _check_fingerprint(path, stored, problem, case, allow_code_change)
        else:
            logger.warning(
                "%s has no problem fingerprint: its entries are read by name, but nothing "
                "else ties them to %s",
                path,
                problem.name,
            )
        if "entries" not in record:
            raise ValueError(
                f"{path} has no 'entries' (the design's values by name, the form assay reads); "
                "write it again with save_design"
            )
        flat, source = _entry_values(path, record["entries"], problem), "entries"
    else:
        checked = False
        flat, source = _legacy_values(path, record, problem)
        logger.warning(
            "%s was written by an older assay, without the problem's fingerprint: read from "
            "its %r by position and key, nothing else ties it to %s; save it again to record "
            "the fingerprint",
            path,
            source,
            problem.name,
        )
    dtype = np.asarray(problem.flatten(problem.design)).dtype
    design = problem.unflatten(flat.astype(dtype))
    _check_copies(path, record, problem, flat, design, source)
    rounded = np.flatnonzero(flat.astype(dtype).astype(np.float64) != flat)
    if rounded.size:
        names = [problem.entry_names[i] for i in rounded[:8]]
        logger.warning("%s: entries %s were rounded to the design's dtype %s", path, names, dtype)
    return DesignFile(
        design, case if isinstance(case, str) else None, options, checked, code_changes
    )


def load_design(
    path: str | Path, problem: DesignProblem, *, allow_code_change: bool = False
) -> Design:
    """The design in a file written by `save_design`, checked to belong to `problem`.

    `read_design(path, problem, allow_code_change=...).design`: see `read_design` for what is
    checked and refused.

    Example:
        >>> save_design(tmp_path / "design.json", toy_problem, jnp.array([0.25]), "toy", {})
        >>> load_design(tmp_path / "design.json", toy_problem)
        Array([0.25], dtype=float64)
    """
    return read_design(path, problem, allow_code_change=allow_code_change).design


def _read_record(path: Path) -> dict[str, Any]:
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"design file {path} does not exist") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(
            f"{path} is not a design file written by assay ({error}); expected a JSON object "
            "with the design's 'entries' by name"
        ) from None
    if not isinstance(record, dict):
        raise ValueError(
            f"{path} is not a design file written by assay: it holds a JSON "
            f"{type(record).__name__}, expected an object with the design's 'entries' by name"
        )
    return record


def _check_fingerprint(
    path: Path,
    stored: Any,
    problem: DesignProblem,
    case: Any,
    allow_code_change: bool,
) -> tuple[str, ...]:
    """The code differences let through; raise for any other difference."""
    if not isinstance(stored, Mapping) or not isinstance(stored.get("parts"), Mapping):
        raise ValueError(
            f"{path}: its 'problem_fingerprint' is damaged (expected an object with 'digest' "
            "and 'parts'); restore it, or delete the key to read the entries by name unchecked"
        )
    ours = problem_fingerprint(problem)
    if stored.get("digest") == ours["digest"] and stored["parts"] == ours["parts"]:
        return ()
    parts = differing_parts(stored, ours)
    if not parts:
        raise ValueError(
            f"{path}: its 'problem_fingerprint' digest does not match its parts (edited?); "
            "restore it, or delete the key to read the entries by name unchecked"
        )
    differences = fingerprint_differences(stored, ours)
    listed = "; ".join(differences)
    if set(parts) <= set(CODE_PARTS):
        if allow_code_change:
            logger.warning(
                "%s: read although the code of its problem differs from %s's: %s",
                path,
                problem.name,
                listed,
            )
            return tuple(differences)
        raise ValueError(
            f"{path} was written for a problem whose code differs from this one's: {listed}. If "
            "the difference leaves what the design means as it was (an edit that changes no "
            "number, say), read it with load_design(path, problem, allow_code_change=True) (the "
            "difference is logged); otherwise give the design file written for this problem, or "
            "optimize it again"
        )
    written = f" (written for {case!r})" if isinstance(case, str) else ""
    raise ValueError(
        f"{path} holds a design of another problem{written}: {listed}.{x64_hint(differences)} "
        "Give the design file written for this problem, or optimize this problem to make one"
    )


def _entry_values(path: Path, entries: Any, problem: DesignProblem) -> np.ndarray:
    if not isinstance(entries, Mapping):
        raise ValueError(
            f"{path}: 'entries' must be an object from entry names to numbers, got "
            f"{type(entries).__name__}"
        )
    names = problem.entry_names
    known = set(names)
    missing = [name for name in names if name not in entries]
    unknown = [name for name in entries if name not in known]
    if missing or unknown:
        raise ValueError(
            f"{path}: its 'entries' do not name this problem's design entries (missing "
            f"{listing(missing)}, unknown {listing(unknown)}); {problem.name}'s entries are "
            f"{listing(list(names))}"
        )
    bad = [name for name in names if not is_number(entries[name])]
    if bad:
        raise ValueError(
            f"{path}: entries {listing(bad)} are not numbers: "
            f"{', '.join(f'{n}={entries[n]!r}' for n in bad[:4])}"
        )
    return np.array([float(entries[name]) for name in names], dtype=np.float64)


def _legacy_values(
    path: Path, record: Mapping[str, Any], problem: DesignProblem
) -> tuple[np.ndarray, str]:
    """The values of a file written before `entries`: from `design`, else `flat`."""
    if "design" in record:
        try:
            return nested_values(record["design"], problem), "design"
        except ValueError as error:
            raise ValueError(
                f"{path} holds a design of another problem (written for "
                f"{record.get('case')!r}): {error}"
            ) from None
    if "flat" not in record:
        raise ValueError(
            f"{path} is not a design file written by assay: it has no 'entries' (the design's "
            "values by name), nor the 'design' or 'flat' of an older file"
        )
    flat = number_list(record["flat"])
    if flat is None:
        raise ValueError(f"{path}: its 'flat' is not a list of numbers")
    if flat.shape != (problem.size,):
        raise ValueError(
            f"{path} holds {flat.size} design values, but {problem.name} has {problem.size}"
        )
    return flat, "flat"


def _check_copies(
    path: Path,
    record: Mapping[str, Any],
    problem: DesignProblem,
    flat: np.ndarray,
    design: Design,
    source: str,
) -> None:
    """Refuse a file whose copies of the design disagree with what was read (`source`)."""
    names = problem.entry_names
    problems = []
    for copy in _COPIES:
        if copy == source or copy not in record:
            continue
        if copy == "sha256":
            if record["sha256"] != design_hash(problem, design):
                problems.append(f"'sha256' is not the hash of the {source!r} values")
            continue
        if copy == "flat":
            other = number_list(record["flat"])
        else:
            try:
                other = nested_values(record["design"], problem)
            except ValueError:
                other = None
        if other is None or other.shape != flat.shape:
            problems.append(f"{copy!r} does not hold this problem's {flat.size} values")
            continue
        where = np.flatnonzero(other != flat)
        if where.size:
            i = int(where[0])
            problems.append(
                f"{copy!r} has {names[i]}={float(other[i])!r} where {source!r} has "
                f"{float(flat[i])!r}" + (f" (and {where.size - 1} more)" if where.size > 1 else "")
            )
    if problems:
        copies = ", ".join(repr(copy) for copy in _COPIES if copy != source)
        raise ValueError(
            f"{path}: its copies of the design disagree with {source!r} ({'; '.join(problems)}). "
            f"assay reads {source!r}; {copies} are copies for other readers. Edit {source!r} "
            "and delete the copies (or make them agree)"
        )
