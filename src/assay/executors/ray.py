"""`RayExecutor`: tasks on the workers of a Ray cluster, or of a private local instance.

One Ray actor per worker, one CPU and one JAX device each, serves many tasks: its `context`
(what tasks cache: loaded problems, compiled functions) lives as long as the actor. Items travel
as Ray sends arguments, by cloudpickle. A worker that dies mid-task is restarted by Ray and its
task runs again (on it or on another worker); tasks are deterministic, so nothing changes.

With no address, `RayExecutor` starts a private local Ray instance for the run and shuts it down
after it: every process listens on 127.0.0.1 only, and Ray's auth token and session files live in a
temporary directory that is removed afterwards (the user's home is untouched). A remote cluster is
only ever the address the user gives. See `docs/cluster.md`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import shutil
import tempfile
import warnings
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

from assay.executors.base import (
    OnResult,
    TaskFunction,
    apply_jax_settings,
    jax_settings,
    worker_xla_flags,
)

__all__ = ["RayExecutor"]

logger = logging.getLogger(__name__)

_WORKER_START_TIMEOUT_S = 300.0
"""Seconds the workers may take to start (a worker imports JAX; a cluster may add nodes)."""


class _Worker:
    """A Ray actor's state: one per worker process, with the context its tasks cache in."""

    def __init__(self, settings: Mapping[str, Any]) -> None:
        apply_jax_settings(settings)
        self._context: dict[str, Any] = {}

    def pid(self) -> int:
        return os.getpid()

    def call(self, task: TaskFunction, item: Any) -> Any:
        return task(self._context, item)


_ACTOR_CLASS: Any = None


def _actor_class() -> Any:
    global _ACTOR_CLASS
    if _ACTOR_CLASS is None:
        import ray

        _ACTOR_CLASS = ray.remote(_Worker)
    return _ACTOR_CLASS


@dataclasses.dataclass
class _Session:
    actors: list[Any]
    pids: list[int]
    owns_ray: bool
    temporary: str | None
    preexisting: set[int]
    environment: dict[str, str]


class RayExecutor:
    """Run tasks on Ray workers: a cluster at `address`, or a private local instance.

    Args:
        address: `None` starts a local Ray instance for the run (loopback only, files in a
            temporary directory, shut down afterwards), or uses the Ray connection this process
            already has; `"auto"` joins the cluster this machine belongs to (`ray start`);
            `"host:port"` joins a cluster's head; `"ray://host:port"` connects through Ray Client.
        num_workers: worker actors (one CPU each); `None`: one per CPU of the cluster.
        num_cpus: CPUs of a local instance (`None`: this machine's). Ignored with an address.
        max_retries: times a task is run again after its worker died (Ray restarts the actor
            as often), and times assay resubmits it after that.
        worker_env: further environment variables for the workers. `XLA_FLAGS` defaults to the
            caller's with one host device per worker.
        temp_dir: where a local instance's temporary directory is made (default: the system's
            temporary directory; keep it short, Ray puts Unix sockets in it).

    The executor starts on first use and stops after that call; `with RayExecutor() as
    executor:` keeps one instance, with its workers and their compiled functions, over several
    calls.

    Example:
        >>> with RayExecutor(num_workers=2) as executor:  # doctest: +SKIP
        ...     certificate = assay.certify(problem, design, key=key, executor=executor)
    """

    def __init__(
        self,
        address: str | None = None,
        num_workers: int | None = None,
        *,
        num_cpus: int | None = None,
        max_retries: int = 3,
        worker_env: Mapping[str, str] | None = None,
        temp_dir: str | os.PathLike[str] | None = None,
    ) -> None:
        if address is not None and (not isinstance(address, str) or not address.strip()):
            raise ValueError(
                "address must be None (a local instance), 'auto', 'host:port' or "
                f"'ray://host:port', got {address!r}"
            )
        for name, value, minimum in (
            ("num_workers", num_workers, 1),
            ("num_cpus", num_cpus, 1),
            ("max_retries", max_retries, 0),
        ):
            if value is None and name in ("num_workers", "num_cpus"):
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
        env = dict(worker_env or {})
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in env.items()):
            raise ValueError(f"worker_env must map strings to strings, got {worker_env!r}")
        if temp_dir is not None and not os.path.isdir(temp_dir):
            raise ValueError(f"temp_dir must be an existing directory, got {str(temp_dir)!r}")
        self.address = address
        self.num_workers = num_workers
        self.num_cpus = num_cpus
        self.max_retries = max_retries
        self.worker_env = env
        self.temp_dir = None if temp_dir is None else os.fspath(temp_dir)
        self._session: _Session | None = None
        self._depth = 0

    def __repr__(self) -> str:
        return f"RayExecutor(address={self.address!r}, num_workers={self.num_workers!r})"

    # --- lifetime -------------------------------------------------------------------------------

    def __enter__(self) -> RayExecutor:
        self._enter()
        return self

    def __exit__(self, *exc: object) -> None:
        self._exit()

    def _enter(self) -> _Session:
        if self._session is None:
            self._session = self._start()
        self._depth += 1
        return self._session

    def _exit(self) -> None:
        self._depth -= 1
        if self._depth == 0 and self._session is not None:
            session, self._session = self._session, None
            self._stop(session)

    @contextlib.contextmanager
    def _running(self) -> Iterator[_Session]:
        session = self._enter()
        try:
            yield session
        finally:
            self._exit()

    def _start(self) -> _Session:
        import ray

        owns_ray, temporary = False, None
        before = _descendants()
        environment = dict(os.environ)
        if ray.is_initialized():
            if self.address is not None:
                raise ValueError(
                    f"Ray is already initialized in this process, so RayExecutor cannot connect "
                    f"to {self.address!r}; call ray.shutdown() first or pass address=None to use "
                    "the existing connection"
                )
        elif self.address is None:
            temporary = tempfile.mkdtemp(prefix="assay-ray-", dir=self.temp_dir)
            home = os.path.join(temporary, "home")
            os.mkdir(home)
            # Every process of the instance inherits this environment: HOME keeps Ray's auth
            # token out of the user's home, and the cluster flag set to 0 makes each Ray process
            # bind 127.0.0.1 only (measured with psutil, Ray 2.60 on Linux). `ray.init` sets
            # RAY_AUTH_MODE itself; it is restored too, so this process's environment is as it was.
            override = {"HOME": home, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
            saved = {name: os.environ.get(name) for name in (*override, "RAY_AUTH_MODE")}
            os.environ.update(override)
            # Ray reads that flag when it is imported; this process imported Ray already, so its
            # copy of the flag is set too (Ray's private constant; measured: without it the
            # instance binds every interface even with the variable set, and setting only the
            # constant without the variable leaves the workers on every interface).
            from ray._private import ray_constants

            cluster_flag = ray_constants.ENABLE_RAY_CLUSTER
            ray_constants.ENABLE_RAY_CLUSTER = False
            # This process caches the auth token it last loaded: forgotten, so that Ray writes a
            # fresh one into the temporary HOME (with a stale one, a second local instance in
            # the same process never starts: its GCS finds no token and aborts).
            _forget_auth_token()
            try:
                with _quiet_fork():
                    ray.init(
                        num_cpus=self.num_cpus or os.cpu_count() or 1,
                        include_dashboard=False,
                        _temp_dir=os.path.join(temporary, "ray"),
                        log_to_driver=False,
                        logging_level=logging.WARNING,
                    )
            except BaseException:
                shutil.rmtree(temporary, ignore_errors=True)
                raise
            finally:
                ray_constants.ENABLE_RAY_CLUSTER = cluster_flag
                for name, value in saved.items():
                    if value is None:
                        os.environ.pop(name, None)
                    else:
                        os.environ[name] = value
            owns_ray = True
        else:
            with _quiet_fork():
                ray.init(address=self.address, log_to_driver=False, logging_level=logging.WARNING)
            owns_ray = True
        actors: list[Any] = []
        try:
            workers = self.num_workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
            actors = [self._new_actor() for _ in range(workers)]
            started = [actor.pid.remote() for actor in actors]
            pids = [int(pid) for pid in ray.get(started, timeout=_WORKER_START_TIMEOUT_S)]
        except ray.exceptions.GetTimeoutError:
            free = ray.available_resources().get("CPU", 0.0)
            self._stop(_Session(actors, [], owns_ray, temporary, before, environment))
            raise RuntimeError(
                f"{workers} Ray workers (one CPU each) did not start within "
                f"{_WORKER_START_TIMEOUT_S:g} s; the cluster has {free:g} CPUs free: pass a "
                "smaller num_workers, or free the CPUs that other actors hold"
            ) from None
        except BaseException:
            self._stop(_Session(actors, [], owns_ray, temporary, before, environment))
            raise
        logger.info("Ray executor: %d workers (%s)", workers, self.address or "local instance")
        return _Session(actors, pids, owns_ray, temporary, before, environment)

    def _new_actor(self) -> Any:
        env = {"XLA_FLAGS": worker_xla_flags(os.environ.get("XLA_FLAGS", ""))}
        env.update(self.worker_env)
        return (
            _actor_class()
            .options(
                num_cpus=1,
                max_restarts=self.max_retries,
                max_task_retries=self.max_retries,
                runtime_env={"env_vars": env},
            )
            .remote(jax_settings())
        )

    def _stop(self, session: _Session) -> None:
        import ray

        for actor in session.actors:
            with contextlib.suppress(Exception):
                ray.kill(actor)
        # A local instance's processes are children of this process, started after
        # `preexisting` was taken: wait for them to end, so that none outlives the run.
        started = _descendants() - session.preexisting if session.temporary is not None else set()
        if session.owns_ray:
            with _quiet_fork():
                ray.shutdown()
            _forget_auth_token()
            _restore_ray_environment(session.environment)
        _reap(started)
        if session.temporary is not None:
            shutil.rmtree(session.temporary, ignore_errors=True)

    # --- facts ----------------------------------------------------------------------------------

    @property
    def workers(self) -> int:
        """Worker actors of the running session, else `num_workers` (or 1 when `None`: the
        cluster's CPUs are known once it runs)."""
        return len(self._session.actors) if self._session is not None else self.num_workers or 1

    @property
    def devices(self) -> int:
        """`workers`: each worker is one JAX device."""
        return self.workers

    def describe(self) -> str:
        """`"ray (<workers> workers, <address or local>)"`."""
        return f"ray ({self.devices} workers, {self.address or 'local'})"

    def worker_pids(self) -> list[int]:
        """Process ids of the workers now (a worker that Ray restarted has a new one)."""
        if self._session is None:
            raise ValueError("the executor is not running: use it inside `with executor:`")
        import ray

        pids = ray.get([actor.pid.remote() for actor in self._session.actors])
        self._session.pids = [int(pid) for pid in pids]
        return list(self._session.pids)

    # --- work -----------------------------------------------------------------------------------

    def map(
        self, task: TaskFunction, items: Sequence[Any], on_result: OnResult | None = None
    ) -> list[Any]:
        """`[task(context, item) for item in items]`, each item a task on some worker."""
        items = list(items)
        results: list[Any] = [None] * len(items)

        def deliver(index: int, value: Any) -> None:
            results[index] = value
            if on_result is not None:
                on_result(index, value)

        with self._running():
            self._schedule(
                len(items), lambda actor, index: actor.call.remote(task, items[index]), deliver
            )
        return results

    def _schedule(
        self, count: int, submit: Callable[[Any, int], Any], deliver: Callable[[int, Any], Any]
    ) -> None:
        """Keep two tasks queued on every worker; resubmit a task whose worker died."""
        import ray
        from ray.exceptions import (
            ActorDiedError,
            ActorUnavailableError,
            ObjectLostError,
            RayActorError,
            RayTaskError,
            WorkerCrashedError,
        )

        session = self._session
        assert session is not None
        pending = deque(range(count))
        running: dict[Any, tuple[int, int]] = {}
        load = [0] * len(session.actors)
        attempts = [0] * count
        try:
            while pending or running:
                for worker in sorted(range(len(load)), key=load.__getitem__):
                    while pending and load[worker] < 2:
                        task = pending.popleft()
                        running[submit(session.actors[worker], task)] = (task, worker)
                        load[worker] += 1
                [ready], _ = ray.wait(list(running), num_returns=1)
                task, worker = running.pop(ready)
                load[worker] -= 1
                try:
                    value = ray.get(ready)
                except RayTaskError as error:
                    cause = getattr(error, "cause", None)
                    if isinstance(cause, ValueError):
                        raise ValueError(str(cause)) from None
                    raise
                except (
                    RayActorError,
                    ActorUnavailableError,
                    WorkerCrashedError,
                    ObjectLostError,
                ) as error:
                    attempts[task] += 1
                    if attempts[task] > self.max_retries:
                        raise RuntimeError(
                            f"task {task} failed on {attempts[task]} workers in a row; "
                            f"last: {error}"
                        ) from error
                    logger.warning(
                        "task %d lost with its worker (%s); running it again", task, error
                    )
                    if isinstance(error, ActorDiedError):
                        session.actors[worker] = self._new_actor()
                    pending.appendleft(task)
                    continue
                deliver(task, value)
        finally:
            # Stopped early (an error, or a callback that raised): the tasks still queued on
            # the workers are cancelled, so that the next run does not wait behind them (a
            # running task finishes; its result is dropped).
            for ref in running:
                with contextlib.suppress(Exception):
                    ray.cancel(ref)


@contextlib.contextmanager
def _quiet_fork() -> Iterator[None]:
    """Silence JAX's warning about `os.fork()` while Ray starts or stops its processes.

    Ray starts its processes with `subprocess` (fork, then exec at once), which runs JAX's
    at-fork hook; the hook's warning is about forks that go on running Python without exec, which
    is not what happens here. Only that one warning is ignored, only around these calls.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning
        )
        yield


def _forget_auth_token() -> None:
    """Drop the Ray auth token this process cached (Ray's private loader; see `_start`)."""
    try:
        # Compiled module: the stubs mypy sees do not list it.
        from ray._raylet import AuthenticationTokenLoader  # type: ignore[attr-defined]
    except ImportError:  # pragma: no cover - a Ray without token authentication
        return
    AuthenticationTokenLoader.instance().reset_cache()


def _restore_ray_environment(before: Mapping[str, str]) -> None:
    """Undo what `ray.init` wrote into this process's environment (`RAY_*`, `PYTHONBREAKPOINT`).

    Ray leaves them set after `ray.shutdown()`; `PYTHONBREAKPOINT` would send a later
    `breakpoint()` to Ray's remote debugger.
    """

    def ours(name: str) -> bool:
        return name.startswith("RAY_") or name == "PYTHONBREAKPOINT"

    for name in [name for name in os.environ if ours(name) and name not in before]:
        del os.environ[name]
    os.environ.update({name: value for name, value in before.items() if ours(name)})


def _descendants() -> set[int]:
    """Process ids of this process's children, grandchildren and so on."""
    import ray  # noqa: F401  (Ray puts its bundled psutil on the path)

    try:
        import psutil
    except ImportError:  # pragma: no cover - psutil comes with Ray
        return set()
    return {child.pid for child in psutil.Process().children(recursive=True)}


def _reap(pids: set[int], timeout: float = 15.0) -> None:
    """Wait for the given (Ray) processes to end; stop the ones still running after `timeout`."""
    try:
        import psutil
    except ImportError:  # pragma: no cover
        return
    processes = []
    for pid in pids:
        with contextlib.suppress(psutil.Error):
            processes.append(psutil.Process(pid))
    _, alive = psutil.wait_procs(processes, timeout=timeout)
    for process in alive:
        with contextlib.suppress(psutil.Error):
            logger.warning(
                "stopping Ray process %d (%s) left after shutdown", process.pid, process.name()
            )
            process.kill()
    psutil.wait_procs(alive, timeout=5.0)
