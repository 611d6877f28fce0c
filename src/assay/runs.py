"""Run directories: what a command writes, in files a person or a later command can read back."""

from __future__ import annotations

import csv
import io
import json
import platform
from collections.abc import Iterable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import jax
import numpy as np

from assay._io import atomic_write_bytes, atomic_write_json, fingerprint
from assay._types import Design
from assay.optimize.result import IterationRecord, OptimizeResult
from assay.problem import DesignProblem


def versions() -> dict[str, str]:
    """Versions of assay and the numerical stack, for provenance."""
    import numpyro
    import scipy

    from assay import __version__

    return {
        "assay": __version__,
        "jax": jax.__version__,
        "numpyro": numpyro.__version__,
        "scipy": scipy.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def now() -> str:
    """The current UTC time in ISO 8601."""
    return datetime.now(UTC).isoformat(timespec="seconds")


def design_record(problem: DesignProblem, design: Design, case: str, options: dict) -> dict:
    """A JSON-ready record of a design: its flat values, the nested form and what it is for."""
    flat = np.asarray(problem.flatten(design), dtype=np.float64)
    return {
        "case": case,
        "options": options,
        "flat": flat.tolist(),
        "design": jax.tree_util.tree_map(lambda leaf: np.asarray(leaf).tolist(), design),
        "sha256": fingerprint(flat),
    }


def save_design(path: Path, problem: DesignProblem, design: Design, case: str, options: dict):
    """Write `design.json` atomically."""
    atomic_write_json(path, design_record(problem, design, case, options))


def load_design(path: str | Path, problem: DesignProblem) -> Design:
    """Read a design saved by `save_design` back into the problem's design structure."""
    path = Path(path)
    try:
        record = json.loads(path.read_text())
        flat = np.asarray(record["flat"], dtype=np.float64)
    except FileNotFoundError:
        raise ValueError(f"design file {path} does not exist") from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise ValueError(
            f"{path} is not a design file written by assay ({error}); "
            "expected a JSON object with a 'flat' list of numbers"
        ) from None
    if flat.shape != (problem.size,):
        raise ValueError(
            f"{path} holds {flat.size} design values, but {problem.name} has {problem.size}"
        )
    return problem.unflatten(flat.astype(np.asarray(problem.flatten(problem.design)).dtype))


def history_csv(history: Iterable[IterationRecord]) -> str:
    """The optimization history as CSV text, one row per iteration."""
    buffer = io.StringIO()
    fields = list(IterationRecord.__dataclass_fields__)
    writer = csv.DictWriter(buffer, fieldnames=fields)
    writer.writeheader()
    for record in history:
        writer.writerow(record.to_dict())
    return buffer.getvalue()


def optimization_summary(result: OptimizeResult) -> dict[str, Any]:
    """The figures of an optimization run as a JSON-ready dict."""
    return {
        "method": result.method,
        "gradient": result.gradient,
        "status": result.status,
        "message": result.message,
        "iterations": result.iterations,
        "evaluations": result.evaluations,
        "initial": {
            "objective": result.initial_objective,
            "mean": result.initial_mean,
            "variance": result.initial_variance,
        },
        "optimized": {
            "objective": result.objective,
            "mean": result.mean,
            "variance": result.variance,
        },
        "timings": {"compile": result.compile_time, "optimize": result.run_time},
        "settings": result.settings,
    }


def write_optimization(
    out: Path, problem: DesignProblem, result: OptimizeResult, case: str, options: dict
) -> None:
    """Write `design.json`, `history.csv` and `optimize.json` into a run directory."""
    out.mkdir(parents=True, exist_ok=True)
    save_design(out / "design.json", problem, result.design, case, options)
    atomic_write_bytes(out / "history.csv", history_csv(result.history).encode())
    summary = optimization_summary(result)
    summary["provenance"] = {"versions": versions(), "time": now(), "case": case}
    atomic_write_json(out / "optimize.json", summary)
