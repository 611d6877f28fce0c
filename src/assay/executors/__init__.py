"""Where tasks run: this process, a Ray cluster or a Dask cluster.

An executor decides only where tasks run (`base.Executor`): `map(task, items, on_result)` runs
`task(context, item)` for every item and calls `on_result(index, result)` here as each finishes.
What the tasks are is the caller's: block maxima cut their blocks into tasks of whole blocks
(`assay.certify.block_task`), and block `b` always draws from `jax.random.fold_in(key, b)`, so a
certificate computed on a cluster equals the one computed here, to the bit, on the same platform.

- `LocalExecutor` runs the tasks in this process (what `executor=None` does).
- `RayExecutor` runs them on Ray workers (`assay.executors.ray`).
- `DaskExecutor` runs them on Dask workers (`assay.executors.dask`).

A new engine is one small class with `workers`, `devices`, `describe`, `map` and `with`. See
`docs/cluster.md`.
"""

from assay.executors.base import Executor, OnResult, TaskFunction, load_cached
from assay.executors.dask import DaskExecutor
from assay.executors.local import LocalExecutor
from assay.executors.ray import RayExecutor

__all__ = [
    "DaskExecutor",
    "Executor",
    "LocalExecutor",
    "OnResult",
    "RayExecutor",
    "TaskFunction",
    "load_cached",
]
