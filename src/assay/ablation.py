"""`ablate`: the run's optimization again with finite differences and with the mean alone.

The paper's ablation: the same sample set, solved with FD gradients instead of AD and without
the variance term (λ = 0), each run a task of an executor, kept in `ablation.json` as it
finishes and resumed from it.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path
from typing import Any

from assay._io import atomic_write_json
from assay.risk import from_variance_weight
from assay.run_config import RunConfig

__all__ = ["ablate"]

logger = logging.getLogger(__name__)


def ablate(config: RunConfig, out: str | Path, executor: Any = None) -> list[dict[str, Any]]:
    """Re-solve with FD instead of AD, and with the mean alone (λ = 0) instead of the run's
    risk, on the same sample set.

    The three optimizations are tasks of `executor` (None: one after another in this process).
    Each takes the configuration's `starts` and keeps the best by objective: `candidates`, a
    choice by certificates, does not apply, since an ablation certifies nothing.
    Each finished run is added to `ablation.json` in `out` at once, and, in this process, each
    run saves its evaluations after every iteration in `out/checkpoints/`: calling `ablate`
    again with the same configuration (after Ctrl-C, say) keeps the finished runs and resumes
    the unfinished one where it stopped; an `ablation.json` of another configuration is
    refused with what differs. The checkpoints are removed once all three are done.

    Returns:
        One row per run (label, gradient, variance weight, risk, mean, variance, wall time,
        evaluations, iterations, status), also written to `ablation.json` in `out`.
    """
    from assay.executors import LocalExecutor
    from assay.sweep import optimization_task

    out = Path(out)
    config.validate(out)  # a bad setting, case or option fails here, before anything is written
    out.mkdir(parents=True, exist_ok=True)
    risk = config.objective_risk()
    weight = risk.variance_weight
    objective = f"λ = {weight:g}" if weight is not None else str(risk)
    variants = [
        (f"AD, {objective}", "ad", risk),
        (f"FD, {objective}", "fd", risk),
        ("AD, λ = 0", "ad", from_variance_weight(0.0)),
    ]
    identity = config.to_toml()
    path = out / "ablation.json"
    finished = _finished_ablation_rows(path, config)
    if finished:
        logger.info("ablation: %d of %d runs resumed from %s", len(finished), len(variants), path)
    local = executor is None or isinstance(executor, LocalExecutor)
    checkpoints = out / "checkpoints"
    settings = {
        "samples": config.samples,
        "method": config.method,
        "max_iterations": config.max_iterations,
        "starts": config.starts,
    }
    todo = [variant for variant in variants if variant[0] not in finished]
    items = []
    for label, gradient, variant_risk in todo:
        logger.info("ablation: %s", label)
        task_settings: dict[str, Any] = {**settings, "gradient": gradient, "risk": variant_risk}
        if local:
            checkpoints.mkdir(exist_ok=True)
            task_settings["checkpoint"] = checkpoints / _checkpoint_name(identity, label)
        items.append((config.case, config.options, config.seed, task_settings))

    def rows_in_order() -> list[dict[str, Any]]:
        return [finished[label] for label, _, _ in variants if label in finished]

    def keep(index: int, result: Any) -> None:
        label, gradient, variant_risk = todo[index]
        finished[label] = {
            "run": label,
            "gradient": gradient,
            "variance_weight": variant_risk.variance_weight,
            "risk": str(variant_risk),
            "mean": result.mean,
            "variance": result.variance,
            "wall_time": result.time,
            "evaluations": result.evaluations,
            "iterations": result.iterations,
            "status": result.status,
        }
        atomic_write_json(path, {"config": identity, "rows": rows_in_order()})

    if items:
        (executor or LocalExecutor()).map(optimization_task, items, keep)
    for label, _, _ in variants:
        (checkpoints / _checkpoint_name(identity, label)).unlink(missing_ok=True)
    if checkpoints.is_dir() and not any(checkpoints.iterdir()):
        checkpoints.rmdir()
    return rows_in_order()


def _checkpoint_name(identity: str, label: str) -> str:
    """One checkpoint file per configuration and ablation run."""
    digest = hashlib.sha256(f"{identity}\n{label}".encode()).hexdigest()[:12]
    return f"ablation-{digest}.npz"


def _finished_ablation_rows(path: Path, config: RunConfig) -> dict[str, dict[str, Any]]:
    """The rows of an earlier ablation of `config`, by run label (none without the file).

    Raises:
        ValueError: the file is unreadable or holds an ablation of another configuration.
    """
    if not path.exists():
        return {}
    try:
        saved = json.loads(path.read_text())
        rows = saved["rows"]
        stored = saved["config"]
        if not isinstance(stored, str):
            raise TypeError
    except (OSError, ValueError, KeyError, TypeError):
        raise ValueError(f"cannot read {path}; delete it to start the ablation afresh") from None
    config.check_matches(stored, path, "an ablation")
    return {row["run"]: row for row in rows}
