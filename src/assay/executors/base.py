"""What every executor is: the `Executor` protocol, and what its workers share.

An executor decides only where tasks run. Its one method, `map(task, items, on_result)`, runs
`task(context, item)` once per item and calls `on_result(index, result)` in the calling process
as each finishes, so the caller can store and checkpoint results as they come. A task is a
module-level function (it travels by name); an item is any picklable value (an executor that
runs tasks elsewhere pickles it, as Ray and Dask do: by cloudpickle). What a task computes and
how work is cut into items belongs to the caller (block maxima: `assay.certify.block_task`).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import jax

if TYPE_CHECKING:
    from assay.problem import DesignProblem

__all__ = [
    "JAX_SETTINGS",
    "Executor",
    "OnResult",
    "TaskFunction",
    "apply_jax_settings",
    "jax_settings",
    "load_cached",
    "worker_xla_flags",
]

TaskFunction = Callable[[dict[str, Any], Any], Any]
"""`task(context, item) -> result`: a module-level function (it travels by name) run once per
item; `context` is a dict that lives as long as the worker, for caching loaded problems
(`load_cached`) and compiled functions."""

OnResult = Callable[[int, Any], Any]
"""`on_result(index, result)`, called in the calling process as each task finishes."""

JAX_SETTINGS = ("jax_enable_x64", "jax_numpy_rank_promotion", "jax_default_prng_impl")
"""JAX settings that change numbers: workers in other processes take the caller's."""


@runtime_checkable
class Executor(Protocol):
    """Where tasks run: `LocalExecutor`, `RayExecutor` and `DaskExecutor` implement it.

    An executor is a context manager: inside `with executor:` it keeps its workers (and what
    they cached) over several calls; `map` outside one starts and stops them around the call.
    """

    @property
    def workers(self) -> int:
        """Tasks that run at the same time (1 for this process)."""
        ...

    @property
    def devices(self) -> int:
        """JAX devices of all workers together; a task runs on `devices // workers` of them."""
        ...

    def describe(self) -> str:
        """A short description for provenance, e.g. `"local"` or `"ray (2 workers, local)"`."""
        ...

    def map(
        self, task: TaskFunction, items: Sequence[Any], on_result: OnResult | None = None
    ) -> list[Any]:
        """`[task(context, item) for item in items]`, each item a task; `on_result(index,
        result)` is called here as each one finishes (in any order)."""
        ...

    def __enter__(self) -> Any: ...

    def __exit__(self, *exc: object) -> Any: ...


def load_cached(context: dict[str, Any], spec: str, options: Mapping[str, Any]) -> DesignProblem:
    """The problem `load_problem(spec, **options)`, loaded once per worker `context`.

    Example:
        >>> context = {}
        >>> load_cached(context, "toy", {}) is load_cached(context, "toy", {})
        True
    """
    from assay.cases import load_problem

    problems = context.setdefault("problems", {})
    name = repr((spec, sorted(options.items())))
    if name not in problems:
        problems[name] = load_problem(spec, **options)
    return problems[name]


def jax_settings() -> dict[str, Any]:
    """This process's values of `JAX_SETTINGS`, for workers elsewhere to take.

    Example:
        >>> jax_settings()["jax_enable_x64"]
        True
    """
    return {name: getattr(jax.config, name) for name in JAX_SETTINGS}


def apply_jax_settings(settings: Mapping[str, Any]) -> None:
    """Set each of `settings` in this process's JAX where it differs (a no-op where the task
    runs in the caller's process).

    Example:
        >>> apply_jax_settings(jax_settings())  # the same values: nothing changes
    """
    for name, value in settings.items():
        if getattr(jax.config, name) != value:
            jax.config.update(name, value)


def worker_xla_flags(flags: str) -> str:
    """`XLA_FLAGS` for a worker process: the caller's, with one host device (a worker is one
    core's task).

    Example:
        >>> worker_xla_flags("--a --xla_force_host_platform_device_count=4")
        '--a  --xla_force_host_platform_device_count=1'
    """
    flags = re.sub(r"--xla_force_host_platform_device_count=\S*", "", flags)
    return f"{flags} --xla_force_host_platform_device_count=1".strip()
