"""`DaskExecutor`: tasks on the workers of a Dask cluster (`dask.distributed`).

Give it a `distributed.Client` you made (a `LocalCluster`, a `dask_jobqueue.SLURMCluster`, a
cluster of `dask worker` processes, ...), a scheduler's address, or nothing: then it starts a
private cluster on this machine for the run, listening on 127.0.0.1 only. Items travel as Dask
sends arguments, by cloudpickle; the scheduler runs a task again when its worker is lost, and
tasks are deterministic, so nothing changes. See `docs/cluster.md`.
"""

from __future__ import annotations

import contextlib
import os
import weakref
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

from assay.executors.base import (
    OnResult,
    TaskFunction,
    apply_jax_settings,
    jax_settings,
    worker_xla_flags,
)

__all__ = ["DaskExecutor"]

_CONTEXTS: weakref.WeakKeyDictionary[Any, dict[str, Any]] = weakref.WeakKeyDictionary()
"""Each Dask worker's task `context`, kept as long as the worker (several in-process workers
share a process, each with its own)."""


def _on_worker(settings: Mapping[str, Any], task: TaskFunction, item: Any) -> Any:
    """What a Dask worker runs: the caller's JAX settings, then `task(context, item)`."""
    from distributed import get_worker

    apply_jax_settings(settings)
    return task(_CONTEXTS.setdefault(get_worker(), {}), item)


@contextlib.contextmanager
def _environment_kept() -> Iterator[None]:
    """Undo what Dask writes into this process's environment while it starts or stops worker
    processes: a nanny sets the variables it wants its worker to start with
    (`distributed.nanny.pre-spawn-environ`: `OMP_NUM_THREADS=1` and others, `PYTHONHASHSEED`)
    here before spawning it, and leaves them set (seen with distributed 2026.11)."""
    saved = dict(os.environ)
    try:
        yield
    finally:
        for name in [name for name in os.environ if name not in saved]:
            del os.environ[name]
        os.environ.update(saved)


class DaskExecutor:
    """Run tasks on the workers of a Dask cluster.

    Args:
        client: a `distributed.Client` (used as it is and left open), a scheduler address
            (`"tcp://host:8786"`: a client is connected for the run), or `None`: a private
            cluster of `num_workers` worker processes on this machine (one thread each, every
            server on 127.0.0.1, `XLA_FLAGS` with one host device per worker), shut down after
            the run.
        num_workers: workers of the private cluster; `None`: one per CPU. Only with
            `client=None`.

    A worker runs its tasks with the caller's JAX settings that change numbers (64-bit mode,
    rank promotion, the PRNG implementation). `with DaskExecutor() as executor:` keeps the
    cluster (and what its workers cached: problems, compiled functions) over several calls.
    Worker processes are started by `multiprocessing`'s spawn: a script that makes a private
    cluster must guard its work with `if __name__ == "__main__":`.

    Example:
        >>> from distributed import Client, LocalCluster  # doctest: +SKIP
        >>> cluster = LocalCluster(n_workers=4, threads_per_worker=1)  # doctest: +SKIP
        >>> with Client(cluster) as client:  # doctest: +SKIP
        ...     certificate = assay.certify(
        ...         problem, design, key=key, executor=DaskExecutor(client)
        ...     )
    """

    def __init__(self, client: Any = None, *, num_workers: int | None = None) -> None:
        if client is not None and not isinstance(client, str) and not hasattr(client, "submit"):
            raise ValueError(
                "client must be a distributed.Client, a scheduler address such as "
                f"'tcp://host:8786', or None (a private local cluster), got {client!r}"
            )
        if isinstance(client, str) and not client.strip():
            raise ValueError("client must be a non-empty scheduler address, got ''")
        if num_workers is not None:
            if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
                raise ValueError(f"num_workers must be an integer >= 1, got {num_workers!r}")
            if client is not None:
                raise ValueError(
                    "num_workers sizes the private local cluster: with a client or an "
                    "address, the cluster's own workers run the tasks"
                )
        self.client = client
        self.num_workers = num_workers
        self._running_client: Any = None
        self._owned: list[Any] = []
        self._depth = 0

    def __repr__(self) -> str:
        return f"DaskExecutor(client={self.client!r}, num_workers={self.num_workers!r})"

    # --- lifetime -------------------------------------------------------------------------------

    def __enter__(self) -> DaskExecutor:
        if self._running_client is None:
            self._running_client = self._connect()
        self._depth += 1
        return self

    def __exit__(self, *exc: object) -> None:
        self._depth -= 1
        if self._depth == 0:
            self._running_client = None
            owned, self._owned = self._owned, []
            with _environment_kept():  # a worker restarted meanwhile set it again
                for thing in reversed(owned):  # the client, then its cluster
                    thing.close()

    def _connect(self) -> Any:
        from distributed import Client, LocalCluster

        if self.client is not None and not isinstance(self.client, str):
            return self.client
        if isinstance(self.client, str):
            client = Client(self.client)
        else:
            flags = worker_xla_flags(os.environ.get("XLA_FLAGS", ""))
            with _environment_kept():
                cluster = LocalCluster(
                    n_workers=self.num_workers or os.cpu_count() or 1,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address="127.0.0.1:0",
                    worker_dashboard_address="127.0.0.1:0",
                    env={"XLA_FLAGS": flags},
                )
            self._owned.append(cluster)
            client = Client(cluster)
        self._owned.append(client)
        return client

    @contextlib.contextmanager
    def _running(self) -> Iterator[Any]:
        with self:
            yield self._running_client

    # --- facts ----------------------------------------------------------------------------------

    @property
    def workers(self) -> int:
        """Worker threads of the cluster now (at least 1); `num_workers` (or 1) for a cluster
        that is not running yet."""
        client = self._running_client
        if client is None and self.client is not None and not isinstance(self.client, str):
            client = self.client
        if client is None:
            return self.num_workers or 1
        return max(1, sum(client.nthreads().values()))

    @property
    def devices(self) -> int:
        """`workers`: each task runs on one JAX device of its worker."""
        return self.workers

    def describe(self) -> str:
        """`"dask (<workers> workers, <scheduler address or local>)"`."""
        where = "local" if self.client is None else self._address()
        return f"dask ({self.workers} workers, {where})"

    def _address(self) -> str:
        if isinstance(self.client, str):
            return self.client
        return str(getattr(self.client.scheduler, "address", "?"))

    # --- work -----------------------------------------------------------------------------------

    def map(
        self, task: TaskFunction, items: Sequence[Any], on_result: OnResult | None = None
    ) -> list[Any]:
        """`[task(context, item) for item in items]`, each item a task on some worker."""
        from distributed import as_completed

        items = list(items)
        results: list[Any] = [None] * len(items)
        settings = jax_settings()
        with self._running() as client:
            futures = {
                client.submit(_on_worker, settings, task, item, pure=False): index
                for index, item in enumerate(items)
            }
            try:
                for future in as_completed(futures):
                    index = futures[future]
                    results[index] = future.result()
                    if on_result is not None:
                        on_result(index, results[index])
            finally:
                # Stopped early (an error, or a callback that raised): the tasks not yet run
                # are cancelled, so that the cluster does not go on computing them.
                client.cancel([future for future in futures if not future.done()])
        return results
