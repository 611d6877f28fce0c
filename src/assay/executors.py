"""Where batches of blocks, and other independent tasks, run: this process or a Ray cluster.

An executor runs *tasks*: a task of block maxima is a run of whole blocks, and block `b` always
draws from `jax.random.fold_in(key, b)`, so a certificate computed on a cluster equals the one
computed here, to the bit, on the same platform. `LocalExecutor` runs in this process (what
`executor=None` does). `RayExecutor` runs tasks on Ray workers: one actor per worker that loads
the problem once from its spec (`assay.cases.load_problem`), compiles the chunk function once and
serves many tasks. A problem holds closures, so it never travels; its spec does. The caller
sends its problem's fingerprint (`assay.fingerprint.problem_fingerprint`) with every task, and a
worker whose loaded problem has another one refuses the task, saying what differs: a spec that
builds another problem than the one passed in (a cost changed in memory, say) is an error, never
a certificate of the spec's problem.

A worker that dies mid-task is restarted by Ray and its task runs again (on it or on another
worker); results are deterministic, so nothing changes. Finished blocks reach the sampling store
as they arrive, so a stopped run resumes.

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
import re
import shutil
import tempfile
import warnings
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from assay._types import Design
from assay.certify.sampling import (
    BlockJob,
    Layout,
    OnBlocks,
    ProblemSpec,
    _check_problem_spec,
    _chunk_function,
    _run_tasks,
    local_chunk_function,
)
from assay.fingerprint import fingerprint_differences, problem_fingerprint
from assay.problem import DesignProblem

__all__ = ["Executor", "LocalExecutor", "RayExecutor", "TaskFunction", "load_cached"]

logger = logging.getLogger(__name__)

TaskFunction = Callable[[dict[str, Any], Any], Any]
"""`function(context, item) -> result`: a module-level function (it travels by name) run once per
item; `context` is a dict that lives as long as the worker, for caching loaded problems
(`load_cached`) and compiled functions."""

OnResult = Callable[[int, Any], Any]
"""`on_result(task_index, result)`, called in the calling process as each task finishes."""

_WORKER_START_TIMEOUT_S = 300.0
"""Seconds the workers may take to start (a worker imports JAX; a cluster may add nodes)."""

_JAX_SETTINGS = ("jax_enable_x64", "jax_numpy_rank_promotion", "jax_default_prng_impl")
"""JAX settings the workers copy from the calling process, so they compute the same numbers."""


@runtime_checkable
class Executor(Protocol):
    """Where tasks run. `LocalExecutor` and `RayExecutor` are the two implementations."""

    @property
    def devices(self) -> int:
        """Devices a block task is sharded over (all workers' together, for provenance)."""
        ...

    def describe(self) -> str:
        """A short description for provenance, e.g. `"local"` or `"ray (2 workers, local)"`."""
        ...

    def task_blocks(self, planned: int, remaining: int) -> int:
        """Blocks per task, given what fits in memory (`planned`) and the blocks to do."""
        ...

    def run_blocks(
        self,
        problem: DesignProblem,
        problem_spec: ProblemSpec | None,
        job: BlockJob,
        layout: Layout,
        design: Design,
        key: jax.Array,
        tasks: Sequence[np.ndarray],
        on_result: OnBlocks,
    ) -> None:
        """Compute `(maxima, failures, top)` of each task (equal-length index arrays) and pass
        them to `on_result(task, maxima, failures, top)` as each task finishes."""
        ...

    def map(
        self, function: TaskFunction, items: Sequence[Any], on_result: OnResult | None = None
    ) -> list[Any]:
        """`[function(context, item) for item in items]`, each item a task."""
        ...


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


def _refuse_other_problem(
    problem_spec: ProblemSpec, expected: Mapping[str, Any], found: Mapping[str, Any]
) -> None:
    """Raise when the worker's problem's fingerprint is not the caller's (see `_Worker`)."""
    if found["digest"] == expected["digest"]:
        return
    differences = fingerprint_differences(
        expected, found, "the caller's problem", "the worker's problem"
    )
    spec, options = problem_spec
    raise ValueError(
        f"problem_spec {problem_spec!r} loads a problem that differs from the one given: "
        f"{'; '.join(differences)}. The workers certify the problem the spec loads, so it must "
        "build exactly the problem passed in: pass the problem "
        f"assay.cases.load_problem({spec!r}, **{dict(options)!r}) itself, or make the spec "
        "build this one (in-memory changes such as dataclasses.replace or freeze do not reach "
        "the workers)"
    )


# --- in this process ----------------------------------------------------------------------------


class LocalExecutor:
    """Run every task in this process, one after another (what `executor=None` does).

    Block tasks shard their block axis over this process's JAX devices (see `DESIGN.md`: set
    `XLA_FLAGS=--xla_force_host_platform_device_count=<cores>` before JAX starts).

    Example:
        >>> executor = LocalExecutor()
        >>> executor.map(lambda context, x: x * x, [1, 2, 3])
        [1, 4, 9]
    """

    def __init__(self) -> None:
        self._context: dict[str, Any] = {}

    def __repr__(self) -> str:
        return "LocalExecutor()"

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    @property
    def devices(self) -> int:
        """This process's JAX devices."""
        return len(jax.devices())

    def describe(self) -> str:
        """`"local"`."""
        return "local"

    def task_blocks(self, planned: int, remaining: int) -> int:
        """All of `planned`: one jitted call per memory-sized chunk."""
        return planned

    def run_blocks(
        self,
        problem: DesignProblem,
        problem_spec: ProblemSpec | None,
        job: BlockJob,
        layout: Layout,
        design: Design,
        key: jax.Array,
        tasks: Sequence[np.ndarray],
        on_result: OnBlocks,
    ) -> None:
        """Run the block tasks here; `problem_spec` is not needed (the problem is at hand).

        The compiled chunk function is kept per problem (while the problem lives) and job, so
        certifying a second design of the same problem, as `assay run` does, compiles nothing.
        """
        run_chunk = local_chunk_function(problem, job, layout, len(tasks[0]), self.devices)
        _run_tasks(run_chunk, design, key, tasks, on_result)

    def map(
        self, function: TaskFunction, items: Sequence[Any], on_result: OnResult | None = None
    ) -> list[Any]:
        """`[function(context, item) for item in items]`, in order."""
        results = []
        for index, item in enumerate(items):
            results.append(function(self._context, item))
            if on_result is not None:
                on_result(index, results[-1])
        return results


# --- on Ray -------------------------------------------------------------------------------------


class _Worker:
    """A Ray actor's state: one per worker process, holding loaded problems and compiled chunks."""

    def __init__(self, settings: Mapping[str, Any]) -> None:
        for name, value in settings.items():
            jax.config.update(name, value)
        self._context: dict[str, Any] = {}
        self._chunks: dict[str, Any] = {}

    def pid(self) -> int:
        return os.getpid()

    def blocks(
        self,
        problem_spec: ProblemSpec,
        fingerprint: Mapping[str, Any],
        job: BlockJob,
        layout: Layout,
        design: Design,
        key_data: np.ndarray,
        key_impl: str,
        indices: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The blocks `indices` of the problem `problem_spec` loads, once its fingerprint is
        found equal to the caller's `fingerprint` (checked on every task: the compiled chunk
        is shared by every caller of the same spec and job)."""
        spec, options = problem_spec
        name = repr((spec, sorted(options.items()), job, layout, len(indices)))
        if name not in self._chunks:
            problem = job.prepare(load_cached(self._context, spec, options))
            chunk = _chunk_function(
                job.values(problem, layout), len(indices), 1, layout.group, job.top_values
            )
            self._chunks[name] = (problem_fingerprint(problem), chunk)
        found, chunk = self._chunks[name]
        _refuse_other_problem(problem_spec, fingerprint, found)
        key = jax.random.wrap_key_data(jnp.asarray(key_data, dtype=jnp.uint32), impl=key_impl)
        maxima, failures, top = chunk(design, key, indices)
        return np.asarray(maxima), np.asarray(failures), np.asarray(top)

    def call(self, function: TaskFunction, item: Any) -> Any:
        return function(self._context, item)


_ACTOR_CLASS: Any = None


def _actor_class() -> Any:
    global _ACTOR_CLASS
    if _ACTOR_CLASS is None:
        import ray

        _ACTOR_CLASS = ray.remote(_Worker)
    return _ACTOR_CLASS


def _worker_xla_flags(flags: str) -> str:
    """The caller's `XLA_FLAGS` with one host device per worker (a worker is one core's task)."""
    flags = re.sub(r"--xla_force_host_platform_device_count=\S*", "", flags)
    return f"{flags} --xla_force_host_platform_device_count=1".strip()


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
        tasks_per_worker: block tasks per worker that a run aims for (smaller tasks balance the
            load and lose less when a worker dies; larger ones cost less overhead).
        worker_env: further environment variables for the workers. `XLA_FLAGS` defaults to the
            caller's with one host device per worker.
        temp_dir: where a local instance's temporary directory is made (default: the system's
            temporary directory; keep it short, Ray puts Unix sockets in it).

    The executor starts on first use and stops after that call; `with RayExecutor() as
    executor:` keeps one instance, with its workers and their compiled functions, over several
    calls.

    Example:
        >>> with RayExecutor(num_workers=1) as executor:  # doctest: +SKIP
        ...     certificate = assay.certify(
        ...         problem, design, key=key, executor=executor, problem_spec=("agv", {})
        ...     )
    """

    def __init__(
        self,
        address: str | None = None,
        num_workers: int | None = None,
        *,
        num_cpus: int | None = None,
        max_retries: int = 3,
        tasks_per_worker: int = 4,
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
            ("tasks_per_worker", tasks_per_worker, 1),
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
        self.tasks_per_worker = tasks_per_worker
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
        env = {"XLA_FLAGS": _worker_xla_flags(os.environ.get("XLA_FLAGS", ""))}
        env.update(self.worker_env)
        settings = {name: getattr(jax.config, name) for name in _JAX_SETTINGS}
        return (
            _actor_class()
            .options(
                num_cpus=1,
                max_restarts=self.max_retries,
                max_task_retries=self.max_retries,
                runtime_env={"env_vars": env},
            )
            .remote(settings)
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
        """Worker actors of the running session (0 when not running)."""
        return 0 if self._session is None else len(self._session.actors)

    @property
    def devices(self) -> int:
        """Workers of the running session (each one device), else `num_workers` or 1."""
        return self.workers or self.num_workers or 1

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

    def task_blocks(self, planned: int, remaining: int) -> int:
        """At most `planned`, small enough for `tasks_per_worker` tasks per worker."""
        share = -(-remaining // (self.devices * self.tasks_per_worker))
        return max(1, min(planned, share))

    # --- work -----------------------------------------------------------------------------------

    def run_blocks(
        self,
        problem: DesignProblem,
        problem_spec: ProblemSpec | None,
        job: BlockJob,
        layout: Layout,
        design: Design,
        key: jax.Array,
        tasks: Sequence[np.ndarray],
        on_result: OnBlocks,
    ) -> None:
        """Run block tasks on the workers, which load the problem from `problem_spec`."""
        problem_spec = _check_problem_spec(problem_spec)
        if problem_spec is None:
            raise ValueError(
                "a RayExecutor needs problem_spec=(spec, options), e.g. ('agv', {}) or "
                "('path/to/file.py:factory', {}): its workers load the problem themselves"
            )
        import ray

        # What the workers must load: the caller's problem as the job simulates it.
        fingerprint = problem_fingerprint(job.prepare(problem))
        key_data = np.asarray(jax.random.key_data(key))
        key_impl = str(jax.random.key_impl(key))
        with self._running():
            design_ref = ray.put(jax.tree_util.tree_map(np.asarray, design))

            def submit(actor: Any, task: int) -> Any:
                return actor.blocks.remote(
                    problem_spec,
                    fingerprint,
                    job,
                    layout,
                    design_ref,
                    key_data,
                    key_impl,
                    tasks[task],
                )

            self._schedule(len(tasks), submit, lambda task, value: on_result(task, *value))

    def map(
        self, function: TaskFunction, items: Sequence[Any], on_result: OnResult | None = None
    ) -> list[Any]:
        """`[function(context, item) for item in items]`, each item a task on some worker."""
        items = list(items)
        results: list[Any] = [None] * len(items)

        def deliver(task: int, value: Any) -> None:
            results[task] = value
            if on_result is not None:
                on_result(task, value)

        with self._running():
            self._schedule(
                len(items), lambda actor, task: actor.call.remote(function, items[task]), deliver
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
