"""Run directories: what a command writes, in files a person or a later command can read back.

`write_optimization` writes an optimization's outputs into a run directory: `design.json` (the
design file, `assay.design_file`), `history.csv` (`history_csv`) and `optimize.json`
(`optimization_summary`, with the provenance: `versions` and `now`, from `assay._provenance`).
The design file's functions (`design_record`, `save_design`, `DesignFile`, `read_design`,
`load_design`) are re-exported here.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from jax.flatten_util import ravel_pytree

from assay._io import atomic_write_bytes, atomic_write_json
from assay._provenance import now, versions
from assay.design_file import DesignFile, design_record, load_design, read_design, save_design
from assay.optimize.result import IterationRecord, OptimizeResult
from assay.problem import DesignProblem

__all__ = [
    "DesignFile",
    "design_record",
    "history_csv",
    "load_design",
    "now",
    "optimization_summary",
    "read_design",
    "save_design",
    "versions",
    "write_optimization",
]


def history_csv(history: Iterable[IterationRecord]) -> str:
    """The optimization history as CSV text, one row per iteration (`IterationRecord.to_dict`:
    a risk's terms beyond the mean and the variance of the cost are columns after the record's
    own, named by their text).

    Example:
        >>> history_csv([]).splitlines()[0]
        'iteration,objective,mean,variance,gradient_norm,evaluations,elapsed'
    """
    rows = [record.to_dict() for record in history]
    buffer = io.StringIO()
    fields = (
        list(rows[0])
        if rows
        else [f for f in IterationRecord.__dataclass_fields__ if f not in ("terms", "start")]
    )
    writer = csv.DictWriter(buffer, fieldnames=fields)
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def optimization_summary(result: OptimizeResult) -> dict[str, Any]:
    """The figures of an optimization run as a JSON-ready dict.

    Example:
        >>> result = assay.optimize(toy_problem, key=jax.random.key(0), samples=8)
        >>> summary = optimization_summary(result)
        >>> summary["method"], str(summary["status"]), sorted(summary["optimized"])
        ('L-BFGS-B', 'converged', ['mean', 'objective', 'terms', 'variance'])
    """
    return {
        "method": result.method,
        "gradient": result.gradient,
        "status": result.status,
        "message": result.message,
        "iterations": result.iterations,
        "evaluations": result.evaluations,
        "risk": result.risk,
        "initial": {
            "objective": result.initial_objective,
            "mean": result.initial_mean,
            "variance": result.initial_variance,
            "terms": result.initial_terms,
        },
        "optimized": {
            "objective": result.objective,
            "mean": result.mean,
            "variance": result.variance,
            "terms": result.terms,
        },
        "held_out": result.held_out,
        "starts": [
            {
                "start": index,
                "initial_design": start.settings["initial_design"],
                "design": np.asarray(ravel_pytree(start.design)[0], dtype=np.float64).tolist(),
                "objective": start.objective,
                "mean": start.mean,
                "variance": start.variance,
                "terms": start.terms,
                "status": start.status,
                "iterations": start.iterations,
            }
            for index, start in enumerate(result.starts)
        ],
        "timings": {"compile": result.compile_time, "optimize": result.run_time},
        "settings": result.settings,
    }


def write_optimization(
    out: Path, problem: DesignProblem, result: OptimizeResult, case: str, options: dict
) -> None:
    """Write `design.json`, `history.csv` and `optimize.json` into a run directory.

    Example:
        >>> result = assay.optimize(toy_problem, key=jax.random.key(0), samples=8)
        >>> write_optimization(tmp_path / "run", toy_problem, result, "toy", {})
        >>> sorted(path.name for path in (tmp_path / "run").iterdir())
        ['design.json', 'history.csv', 'optimize.json']
    """
    out.mkdir(parents=True, exist_ok=True)
    save_design(out / "design.json", problem, result.design, case, options)
    atomic_write_bytes(out / "history.csv", history_csv(result.history).encode())
    summary = optimization_summary(result)
    summary["provenance"] = {"versions": versions(), "time": now(), "case": case}
    atomic_write_json(out / "optimize.json", summary)
