"""What a run directory holds, read once for the report page: `_Run`.

Each file is read once (config.toml, design.json, optimize.json, summary.json, ablation.json,
worst_runs.json, history.csv, certificate-*.json): one that is missing is `None`, and so is one
that cannot be read, with a note saying why. The run's case is loaded when it can be; the
derived values (the flat designs, their entries' names and bounds) are taken from the run's
files first and from the loaded case after.
"""

from __future__ import annotations

import csv
import io
import json
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

_ORDER = ("initial", "optimized", "sensitivity")
_HISTORY_FIELDS = ("iteration", "objective", "mean", "variance")


class _Run:
    """What the run directory holds, read once; a missing or unreadable file is `None`."""

    def __init__(self, folder: Path, load_case: bool) -> None:
        from assay.certify.certificate import Certificate

        self.folder = folder
        self.notes: list[str] = []
        self.config_text = _read_text(folder / "config.toml")
        self.config = self._toml(self.config_text)
        self.design = self._json("design.json")
        self.optimize = self._json("optimize.json")
        self.summary = self._json("summary.json")
        self.ablation = self._json("ablation.json")
        self.worst = self._json("worst_runs.json")
        self.failure = self._json("failure.json")
        self.history = self._history()
        self.certificates: dict[str, Certificate] = {}
        names = sorted(
            (
                p.name[len("certificate-") : -len(".json")]
                for p in folder.glob("certificate-*.json")
                # A run's screening certificates: its summary lists them (`_candidates_section`).
                if not p.name.startswith("certificate-candidate-")
            ),
            key=lambda label: (_ORDER.index(label) if label in _ORDER else len(_ORDER), label),
        )
        for label in names:
            try:
                self.certificates[label] = Certificate.load(folder / f"certificate-{label}.json")
            except (ValueError, KeyError, TypeError) as error:
                self.notes.append(f"certificate-{label}.json could not be read: {error}")
        record = self.design or {}
        self.case = str(record.get("case") or self.config.get("case") or "unknown case")
        options = record.get("options", self.config.get("options", {}))
        self.options: dict[str, Any] = dict(options) if isinstance(options, Mapping) else {}
        self.problem: Any = None
        self.problem_error: str | None = None
        if load_case:
            self._load_problem()
        else:
            self.problem_error = "not loaded (load_case=False)"

    def _json(self, name: str) -> Any:
        text = _read_text(self.folder / name)
        if text is None:
            return None
        try:
            return json.loads(text)
        except json.JSONDecodeError as error:
            self.notes.append(f"{name} is not valid JSON: {error}")
            return None

    def _toml(self, text: str | None) -> dict[str, Any]:
        if text is None:
            return {}
        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as error:
            self.notes.append(f"config.toml is not valid TOML: {error}")
            return {}

    def _history(self) -> dict[str, np.ndarray] | None:
        text = _read_text(self.folder / "history.csv")
        if text is None:
            return None
        rows = list(csv.DictReader(io.StringIO(text)))
        if not rows:
            return {field: np.zeros(0) for field in _HISTORY_FIELDS}
        try:
            return {
                field: np.array([float(row[field]) for row in rows]) for field in _HISTORY_FIELDS
            }
        except (KeyError, TypeError, ValueError) as error:
            self.notes.append(f"history.csv lacks the columns {_HISTORY_FIELDS}: {error}")
            return None

    def _load_problem(self) -> None:
        from assay.cases import load_problem

        try:
            self.problem = load_problem(self.case, **self.options)
        except Exception as error:  # user code may raise anything; the report names it
            self.problem_error = f"{type(error).__name__}: {error}"

    # --- derived values ------------------------------------------------------------------------

    def flat(self, which: str) -> np.ndarray | None:
        """The flat initial or optimized design, from the run's files (else the loaded case)."""
        if which == "optimized":
            # `entries` (by name, in flat order) is what assay reads; `flat` in older files.
            entries = (self.design or {}).get("entries")
            values: Any = list(entries.values()) if isinstance(entries, dict) else None
            if values is None:
                values = (self.design or {}).get("flat")
        else:
            values = (self.design or {}).get("initial_flat")
            if values is None:
                values = ((self.optimize or {}).get("settings") or {}).get("initial_design")
            if values is None and self.problem is not None:
                values = np.asarray(self.problem.flatten(self.problem.design), dtype=np.float64)
        if values is None:
            return None
        try:
            return np.asarray(values, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            return None

    def parameter_names(self, size: int) -> list[str]:
        """One label per flat design entry, by its name (`DesignProblem.entry_names`): the
        names summary.json saved, else design.json's `entries`, else the loaded case's; for
        files of older versions, the paths in design.json's tree, else the flat positions."""
        saved = (self.summary or {}).get("design_names")
        if isinstance(saved, list) and len(saved) == size:
            return [str(name) for name in saved]
        entries = (self.design or {}).get("entries")
        if isinstance(entries, dict) and len(entries) == size:
            return [str(name) for name in entries]
        if self.problem is not None and self.problem.size == size:
            return list(self.problem.entry_names)
        names = list(_json_names((self.design or {}).get("design"), ""))
        if len(names) == size:
            return names
        return [f"theta[{i}]" for i in range(size)]

    def bounds(self, size: int) -> tuple[np.ndarray, np.ndarray] | None:
        if self.problem is None or self.problem.size != size:
            return None
        lower, upper = self.problem.flat_bounds()
        return np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)


def _read_text(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None


def _json_names(value: Any, path: str) -> Iterable[str]:
    """Names of the numbers in a JSON design tree, in `ravel_pytree` order (dict keys sorted),
    as `DesignProblem.entry_names` names them: `gains[1]`, `planner.w[0,2]`, `theta[3]` (a
    rectangular list of numbers is read as one array).

    Example:
        >>> list(_json_names({"gains": [1.0, 2.0], "kd": 0.5, "w": [[1.0], [2.0]]}, ""))
        ['gains[0]', 'gains[1]', 'kd', 'w[0,0]', 'w[1,0]']
    """
    if isinstance(value, Mapping):
        for key in sorted(value):
            yield from _json_names(value[key], f"{path}.{key}" if path else str(key))
        return
    base = path or "theta"
    if not isinstance(value, list):
        yield base
        return
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):  # not rectangular, or holds dicts: a list of subtrees
        for index, item in enumerate(value):
            yield from _json_names(item, f"{base}[{index}]")
        return
    for position in np.ndindex(*array.shape):
        yield f"{base}[{','.join(str(i) for i in position)}]"
