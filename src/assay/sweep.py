"""Multi-seed optimization sweeps: one optimization per seed, locally or on a Ray cluster.

Seed `s` optimizes with `assay._keys.optimization_key(s)`, the key `assay run` gives its
optimization stage for seed `s`, so a sweep's row reproduces that run's optimization. Each
optimization is one task; the problem travels as its spec (`assay.cases.load_problem`) and each
worker loads it once.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from assay._io import atomic_write_json
from assay._keys import optimization_key
from assay._types import Design
from assay.cases import load_problem
from assay.executors import Executor, LocalExecutor, load_cached
from assay.optimize import NonFiniteObjectiveError, optimize
from assay.shipping import check_problem_spec

__all__ = ["SweepResult", "SweepRow", "sweep"]

_NOT_ALLOWED = {
    "key": "the seeds give the keys",
    "checkpoint": "one file cannot hold several runs",
    "callback": "a callback cannot travel to a worker",
}


@dataclasses.dataclass(frozen=True)
class SweepRow:
    """One seed's optimization.

    Attributes:
        seed: the seed (key `assay._keys.optimization_key(seed)`).
        objective: mean + λ variance at the result, on that seed's sample set.
        mean: mean cost at the result.
        variance: variance of the cost at the result.
        status: the optimizer's status, or `"nonfinite"` when the cost became NaN or infinite.
        iterations: iterations completed.
        evaluations: objective-and-gradient evaluations.
        time: seconds the optimization took on its worker, compilation included.
        design: the optimized design (numpy leaves), `None` when the run failed.
        message: the optimizer's message.
    """

    seed: int
    objective: float
    mean: float
    variance: float
    status: str
    iterations: int
    evaluations: int
    time: float
    design: Design | None
    message: str = ""


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """What `sweep` found: one row per seed, in the order the seeds were given.

    Attributes:
        spec: the problem spec.
        options: the problem's options.
        rows: one `SweepRow` per seed.
        settings: the optimize arguments every run shared.
        executor: where the runs ran (`Executor.describe()`).
        wall_time: seconds for the whole sweep.
    """

    spec: str
    options: Mapping[str, Any]
    rows: tuple[SweepRow, ...]
    settings: Mapping[str, Any]
    executor: str
    wall_time: float

    @property
    def best(self) -> SweepRow:
        """The row with the lowest finite objective (the first row when none is finite)."""
        finite = [row for row in self.rows if math.isfinite(row.objective)]
        return min(finite, key=lambda row: row.objective) if finite else self.rows[0]

    def table(self) -> list[dict[str, Any]]:
        """The rows as dicts (seed, objective, mean, variance, status, iterations, evaluations,
        time, design as a flat list, message), ready for a CSV writer or a terminal table."""
        return [
            {
                "seed": row.seed,
                "objective": row.objective,
                "mean": row.mean,
                "variance": row.variance,
                "status": row.status,
                "iterations": row.iterations,
                "evaluations": row.evaluations,
                "time": row.time,
                "design": None if row.design is None else _flat(row.design),
                "message": row.message,
            }
            for row in self.rows
        ]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (what a sweep's `store` holds)."""
        return {
            "spec": self.spec,
            "options": _identity(self.options),
            "settings": _identity(self.settings),
            "executor": self.executor,
            "wall_time": self.wall_time,
            "rows": self.table(),
        }


def _flat(design: Design) -> list[float]:
    leaves = jax.tree_util.tree_leaves(design)
    return [float(x) for leaf in leaves for x in np.asarray(leaf, dtype=np.float64).ravel()]


def optimization_task(
    context: dict[str, Any], item: tuple[str, Mapping[str, Any], int, Mapping[str, Any]]
) -> SweepRow:
    """One optimization `(spec, options, seed, optimize settings)` on whichever worker runs it.

    A `TaskFunction` for an executor's `map`: sweeps run one per seed, ablations one per
    setting. Seed s uses `assay._keys.optimization_key(s)`, the key `assay run` optimizes with.
    """
    spec, options, seed, settings = item
    problem = load_cached(context, spec, options)
    began = time.perf_counter()
    key = optimization_key(seed)
    try:
        result = optimize(problem, key=key, **settings)
    except NonFiniteObjectiveError as error:
        nan = math.nan
        return SweepRow(
            seed, nan, nan, nan, "nonfinite", 0, 0, time.perf_counter() - began, None, str(error)
        )
    return SweepRow(
        seed=seed,
        objective=float(result.objective),
        mean=float(result.mean),
        variance=float(result.variance),
        status=result.status,
        iterations=int(result.iterations),
        evaluations=int(result.evaluations),
        time=float(result.run_time),
        design=jax.tree_util.tree_map(np.asarray, result.design),
        message=str(result.message),
    )


def sweep(
    spec: str,
    options: Mapping[str, Any] | None,
    seeds: Sequence[int],
    executor: Executor | None = None,
    progress: Callable[[int, int], Any] | None = None,
    store: str | Path | None = None,
    **optimize_kwargs: Any,
) -> SweepResult:
    """Optimize the problem `spec` names once per seed and gather the results into one table.

    Args:
        spec: a built-in case name or `"path/to/file.py:factory"` (see `assay.cases`).
        options: the factory's options (`None`: none).
        seeds: distinct integer seeds; seed `s` optimizes with `optimization_key(s)`.
        executor: `None` or `LocalExecutor()` runs the seeds here one after another; a
            `RayExecutor` runs one optimization per task on its workers.
        progress: `progress(done, total)` after each seed finishes (in finishing order).
        store: a JSON file that holds the sweep as it goes: each finished seed is written at
            once (atomically), and a later call with the same spec, options and optimize
            arguments keeps the seeds found there and runs only the others. `None`: nothing
            is written.
        **optimize_kwargs: arguments of `assay.optimize` shared by every run (`samples`,
            `variance_weight`, `method`, `max_iterations`, ...); `key`, `checkpoint` and
            `callback` are not allowed.

    Returns:
        A `SweepResult` with one row per seed, in the order given. A run whose cost became
        non-finite gets status `"nonfinite"` and NaN figures; other errors propagate.

    Example:
        >>> result = sweep("toy", {}, [0, 1], samples=16, max_iterations=3)
        >>> [row.seed for row in result.rows]
        [0, 1]
    """
    began = time.perf_counter()
    checked = check_problem_spec((spec, dict(options or {})))
    assert checked is not None
    spec, options = checked[0], dict(checked[1])
    load_problem(spec, **options)  # a bad spec or option fails here, before any task runs
    seeds = list(seeds)
    if not seeds:
        raise ValueError("seeds must hold at least one seed, got none")
    bad = [s for s in seeds if isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 0]
    if bad:
        raise ValueError(f"seeds must be integers >= 0, got {bad}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct, got {seeds}")
    accepted = set(inspect.signature(optimize).parameters) - {"problem"}
    for name in optimize_kwargs:
        if name in _NOT_ALLOWED:
            raise ValueError(f"sweep does not take {name!r}: {_NOT_ALLOWED[name]}")
        if name not in accepted:
            raise ValueError(
                f"unknown optimize argument {name!r}; optimize takes "
                f"{sorted(accepted - set(_NOT_ALLOWED))}"
            )
    if progress is not None and not callable(progress):
        raise ValueError(f"progress must be a callable(done, total) or None, got {progress!r}")
    if executor is None:
        executor = LocalExecutor()
    if not callable(getattr(executor, "map", None)):
        raise ValueError(f"executor must be None or an assay executor, got {executor!r}")
    settings = dict(optimize_kwargs)
    store_path = Path(store) if store is not None else None
    finished = {} if store_path is None else _stored_rows(store_path, spec, options, settings)
    finished = {seed: row for seed, row in finished.items() if seed in seeds}
    todo = [int(seed) for seed in seeds if int(seed) not in finished]
    items = [(spec, options, seed, settings) for seed in todo]
    done = [len(finished)]
    if progress is not None and finished:
        progress(done[0], len(seeds))

    def result() -> SweepResult:
        return SweepResult(
            spec=spec,
            options=options,
            rows=tuple(finished[int(seed)] for seed in seeds if int(seed) in finished),
            settings=settings,
            executor=executor.describe(),
            wall_time=time.perf_counter() - began,
        )

    def report(index: int, row: SweepRow) -> None:
        finished[row.seed] = row
        done[0] += 1
        if store_path is not None:
            atomic_write_json(store_path, result().to_dict())
        if progress is not None:
            progress(done[0], len(seeds))

    executor.map(optimization_task, items, report)
    return result()


def _identity(settings: Mapping[str, Any]) -> Any:
    return json.loads(json.dumps(dict(settings), sort_keys=True, default=repr))


def _stored_rows(
    path: Path, spec: str, options: Mapping[str, Any], settings: Mapping[str, Any]
) -> dict[int, SweepRow]:
    """The rows of an earlier sweep in `path` with the same problem and settings, by seed."""
    if not path.exists():
        return {}
    try:
        saved = json.loads(path.read_text())
        same = (
            saved["spec"] == spec
            and saved["options"] == _identity(options)
            and saved["settings"] == _identity(settings)
        )
        table = saved["rows"]
    except (OSError, ValueError, KeyError, TypeError):
        raise ValueError(
            f"cannot read the sweep store {path}; delete it or choose another path"
        ) from None
    if not same:
        raise ValueError(
            f"the sweep store {path} holds a sweep of another problem or other settings; "
            "choose another path or delete it"
        )
    problem = load_problem(spec, **options)
    rows = {}
    for row in table:
        design = row["design"]
        rows[int(row["seed"])] = SweepRow(
            seed=int(row["seed"]),
            objective=float(row["objective"]),
            mean=float(row["mean"]),
            variance=float(row["variance"]),
            status=row["status"],
            iterations=int(row["iterations"]),
            evaluations=int(row["evaluations"]),
            time=float(row["time"]),
            design=None
            if design is None
            else jax.tree_util.tree_map(
                np.asarray, problem.unflatten(np.asarray(design, dtype=np.float64))
            ),
            message=row.get("message", ""),
        )
    return rows
