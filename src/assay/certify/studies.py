"""Coverage studies and batteries kept in a JSON file as they run, and resumed from it.

`assay coverage --out FILE` runs through these: `coverage_studies` (one `coverage_study` per
parent) and `run_stored_battery` (a battery of `run_battery`, read back with
`read_battery_store`). Each saves after every parent or cell, atomically, so an interrupted
study keeps what it finished and the same call resumes.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from assay import _keys
from assay._io import atomic_write_json
from assay.certify import coverage
from assay.certify.coverage import BatteryCell

__all__ = ["coverage_studies", "read_battery_store", "run_stored_battery"]


def coverage_studies(
    parents: Sequence[str],
    *,
    seed: int,
    block_size: int = 1000,
    blocks: int = 200,
    repetitions: int = 100,
    content: float = 0.97,
    confidence: float = 0.97,
    method: str = "mle",
    executor: Any = None,
    store: str | os.PathLike[str] | None = None,
) -> dict[str, dict[str, Any]]:
    """One `coverage_study` per parent, each saved to `store` as soon as it is done.

    A parent uses `assay._keys.coverage_key(seed, i)`, where `i` is its place in
    `assay.certify.coverage.PARENTS`, so its numbers do not depend on which parents are given
    with it. `store` is a JSON
    object, parent -> its `CoverageResult.to_dict()` with the `seed` and `key_index` it was
    drawn with. A parent stored with every setting as here is taken from the store; a parent
    not in it is studied and added. A store that holds a parent studied with another setting
    (another seed, say) is refused before any work, as every store of assay is: it says what
    differs and to delete the file or choose another. Interrupted (`KeyboardInterrupt`), the
    store holds every parent finished before.

    Args:
        parents: parent names (`assay.certify.coverage.PARENTS`).
        seed: the seed the parents' keys derive from.
        block_size, blocks, repetitions, content, confidence, method, executor: as in
            `coverage_study`.
        store: the JSON file to resume from and save to; `None` keeps nothing.

    Returns:
        Parent -> its record (as stored), for the parents given, in their order.

    Raises:
        ValueError: `store` exists but is not a JSON object, or holds a parent studied with
            other settings.

    Example:
        >>> import tempfile
        >>> store = Path(tempfile.mkdtemp()) / "coverage.json"
        >>> settings = dict(seed=0, block_size=20, blocks=20, repetitions=2, store=store)
        >>> studied = coverage_studies(["normal"], **settings)
        >>> list(studied["normal"]["rules"]), studied["normal"]["key_index"]
        (['guarded', 'calibrated', 'coherent', 'paper', 'order'], 5)
        >>> list(json.loads(store.read_text()))  # the same call again reads it back
        ['normal']
    """
    path = None if store is None else Path(store)
    results = _stored_coverage(path)
    # What a stored parent must have been studied with to be taken from the store.
    settings: dict[str, Any] = {
        "block_size": block_size,
        "blocks": blocks,
        "repetitions": repetitions,
        "content": content,
        "confidence": confidence,
        "method": method,
    }
    known = list(coverage.PARENTS)
    unknown = [parent for parent in parents if parent not in known]
    if unknown:
        raise ValueError(f"unknown parents {unknown}; the known parents are {sorted(known)}")
    identities = {
        parent: {**settings, "seed": seed, "key_index": known.index(parent)} for parent in parents
    }
    for parent, identity in identities.items():
        stored = results.get(parent)
        differing = [] if stored is None else _differing(stored, identity)
        if differing:
            raise ValueError(
                f"{path} holds parent {parent!r} studied with {', '.join(differing)}; delete "
                "the file or choose another --out"
            )
    for parent, identity in identities.items():
        if parent in results:
            continue
        index = identity["key_index"]
        result = coverage.coverage_study(
            parent, key=_keys.coverage_key(seed, index), executor=executor, **settings
        )
        results[parent] = {**result.to_dict(), "seed": seed, "key_index": index}
        if path is not None:
            atomic_write_json(path, results)
    return {parent: results[parent] for parent in parents}


def _differing(stored: dict[str, Any], identity: dict[str, Any]) -> list[str]:
    """What a stored study was run with that differs from `identity`, as "name X (not Y)"."""
    expected = {**identity, "rules": list(coverage.STUDY_RULES)}
    return [
        f"{name} {stored.get(name)!r} (not {value!r})"
        for name, value in expected.items()
        if (list(stored.get("rules", {})) if name == "rules" else stored.get(name)) != value
    ]


def _stored_coverage(path: Path | None) -> dict[str, Any]:
    """The parents a previous `coverage_studies` saved in `path` (none without a file)."""
    if path is None or not path.exists():
        return {}
    try:
        stored = json.loads(path.read_text())
        if not isinstance(stored, dict):
            raise ValueError
    except (OSError, ValueError):
        raise ValueError(f"cannot read {path}; delete it or choose another --out") from None
    return stored


def _battery_identity(name: str, level: float, seed: int) -> dict[str, Any]:
    return {"battery": name, "level": level, "seed": seed}


def read_battery_store(
    store: str | os.PathLike[str] | None, name: str, *, level: float, seed: int
) -> dict[str, BatteryCell]:
    """The cells of battery `name` that `run_stored_battery` saved in `store` (none without
    the file).

    Raises:
        ValueError: `store` holds another battery, level or seed; the message says to delete
            it or choose another file.

    Example:
        >>> read_battery_store(None, "quick", level=0.97, seed=0)
        {}
    """
    path = None if store is None else Path(store)
    if path is None or not path.is_file():
        return {}
    stored = json.loads(path.read_text(encoding="utf-8"))
    identity = _battery_identity(name, level, seed)
    if stored.get("identity") != identity:
        raise ValueError(
            f"{path} holds another battery ({stored.get('identity')}), not {identity}; "
            "delete it or give another --out"
        )
    return {label: BatteryCell.from_dict(cell) for label, cell in stored["cells"].items()}


def run_stored_battery(
    name: str,
    *,
    seed: int,
    level: float = 0.97,
    store: str | os.PathLike[str] | None = None,
    done: dict[str, BatteryCell] | None = None,
) -> dict[str, BatteryCell]:
    """Battery `name` (`run_battery`) at content and confidence `level`, saved to `store`
    after every cell.

    Its key is `assay._keys.battery_key(seed)`. The cells in `done` (`read_battery_store`)
    are kept and not run again. `store` then holds `{"identity": {"battery", "level",
    "seed"}, "cells": {label: BatteryCell.to_dict()}}`; interrupted (`KeyboardInterrupt`), it
    holds every cell finished before.

    Returns:
        Cell label -> `BatteryCell`, in the battery's order.
    """
    path = None if store is None else Path(store)
    cells: dict[str, BatteryCell] = dict(done or {})
    identity = _battery_identity(name, level, seed)

    def save(label: str, cell: BatteryCell) -> None:
        cells[label] = cell
        if path is not None:
            record = {label: cell.to_dict() for label, cell in cells.items()}
            atomic_write_json(path, {"identity": identity, "cells": record})

    return coverage.run_battery(
        name,
        key=_keys.battery_key(seed),
        content=level,
        confidence=level,
        done=done,
        on_cell=save,
    )
