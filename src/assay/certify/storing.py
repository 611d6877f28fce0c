"""The block-maxima store: a run's finished blocks on disk, so that a stopped run resumes.

A store is one `.npz` file holding the run's identity (kind, metric, block size, design hash,
key, the problem's fingerprint, ...) and the maxima, failure counts and top values of the
contiguous blocks finished so far. A store of another run is an error that says what differs.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from assay._io import atomic_write_npz
from assay.fingerprint import fingerprint_differences

__all__ = ["STORE_FILE", "read_store", "store_differences", "store_file", "write_store"]

STORE_FILE = "block_maxima.npz"
"""The store's file name in a directory given as `store=`."""


def store_file(store: str | os.PathLike[str]) -> Path:
    """The store's file: `store` itself when it ends in `.npz`, else `STORE_FILE` in it.

    Example:
        >>> store_file("runs/a/maxima.npz").name, store_file("runs/a").name
        ('maxima.npz', 'block_maxima.npz')
    """
    path = Path(store)
    if path.suffix == ".npz":
        return path
    if path.exists() and not path.is_dir():
        raise ValueError(f"store must be a .npz file or a directory, got the file {str(path)!r}")
    return path / STORE_FILE


def read_store(
    path: Path, identity: Mapping[str, Any], top_values: int
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray] | None:
    """`(start, maxima, failures, top)` of a store of this run, `None` if there is none."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            stored = json.loads(str(data["identity"]))
            start = int(data["start"])
            maxima = np.asarray(data["maxima"], dtype=np.float64)
            failures = np.asarray(data["failures"], dtype=np.int64)
            top = np.asarray(data["top"], dtype=np.float64) if "top" in data.files else None
    except (OSError, KeyError, ValueError) as error:
        raise ValueError(
            f"store {str(path)!r} is not a block-maxima store written by assay ({error}); "
            "remove it or give another path"
        ) from None
    different = store_differences(stored, identity)
    if different:
        raise ValueError(
            f"store {str(path)!r} belongs to a different run ({'; '.join(different)}); "
            "give a new store path for this problem, design, key, metric and block size, or "
            "delete it (its blocks are then simulated again)"
        )
    if top is None or top.shape != (maxima.shape[0], top_values):
        found = "no top values" if top is None else f"top values of shape {top.shape}"
        raise ValueError(
            f"store {str(path)!r} was written by another version of assay: it holds {found}, "
            f"and this version keeps the {top_values} largest samples of each of its "
            f"{maxima.shape[0]} blocks; delete it (its blocks are then simulated again) or "
            "pass another store="
        )
    return start, maxima, failures, top


def store_differences(stored: Mapping[str, Any], identity: Mapping[str, Any]) -> list[str]:
    """How a stored identity differs from the run's, in words, an entry a line (a problem's
    fingerprint by what differs in it); empty when they agree.

    Example:
        >>> store_differences({"seed": 0, "metric": "cost"}, {"seed": 1, "metric": "cost"})
        ['seed: stored 0, requested 1']
    """
    different = sorted(k for k in set(stored) | set(identity) if stored.get(k) != identity.get(k))
    return [_store_difference(k, stored.get(k), identity.get(k)) for k in different]


def _store_difference(name: str, stored: Any, requested: Any) -> str:
    """One entry of a store's identity that differs from the run's, in words."""
    if name != "problem":
        return f"{name}: stored {stored!r}, requested {requested!r}"
    if not isinstance(stored, Mapping):
        return "it was written without a problem fingerprint, by an older assay"
    differences = fingerprint_differences(stored, requested, "the store", "this problem")
    return f"another problem: {'; '.join(differences)}"


def write_store(
    path: Path,
    identity: Mapping[str, Any],
    start: int,
    maxima: np.ndarray,
    failures: np.ndarray,
    top: np.ndarray,
) -> None:
    """Write the store atomically (`assay._io`: a temporary file beside it, fsynced, renamed).

    Example:
        >>> path = tmp_path / "store.npz"
        >>> write_store(path, {"kind": "worst-case"}, 0, np.ones(2), np.zeros(2), np.ones((2, 1)))
        >>> read_store(path, {"kind": "worst-case"}, 1)[0]
        0
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_npz(
        path,
        identity=np.asarray(json.dumps(identity, sort_keys=True)),
        start=np.asarray(start),
        maxima=maxima,
        failures=failures,
        top=top,
    )
