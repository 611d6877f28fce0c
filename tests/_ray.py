"""One local Ray instance for the whole test session, and the hygiene checks Ray tests share.

Test modules import the session-scoped `ray_executor` fixture (`from _ray import ray_executor`;
pytest puts tests/ on the path). It is one `RayExecutor` with no address for every module, started
as a user's run starts it (loopback only, temporary HOME and Ray directory), two workers; it stops
at the end of the session with checks that none of its processes, none of its files, nothing in
~/.ray and nothing in the environment is left. Other `RayExecutor()`s made while it runs reuse its
connection (and find both CPUs of the instance taken).

Run as a script (`python tests/_ray.py`), it is the child process of the test of a run that
starts its own instance: see `test_executors.test_a_run_starts_its_own_instance_and_cleans_up`.
"""

from __future__ import annotations

import importlib
import json
import os
from pathlib import Path
from typing import Any, ClassVar

import pytest


def psutil() -> Any:
    """Ray's bundled psutil (on the path once Ray is imported)."""
    import ray  # noqa: F401

    return importlib.import_module("psutil")


def descendants() -> set[int]:
    """Process ids of this process's children, grandchildren and so on."""
    return {child.pid for child in psutil().Process().children(recursive=True)}


def gone(pid: int) -> bool:
    """Whether process `pid` has ended (a zombie counts as ended)."""
    ps = psutil()
    try:
        return ps.Process(pid).status() == ps.STATUS_ZOMBIE
    except ps.NoSuchProcess:
        return True


def listening(pids: set[int]) -> dict[str, list[str]]:
    """`{"name (pid)": [addresses]}`: the TCP addresses each of `pids` listens on."""
    ps = psutil()
    found: dict[str, list[str]] = {}
    for pid in pids:
        try:
            process = ps.Process(pid)
            name = f"{process.name()} ({pid})"
            for connection in process.net_connections(kind="inet"):
                if connection.status == ps.CONN_LISTEN:
                    found.setdefault(name, []).append(connection.laddr.ip)
        except ps.NoSuchProcess:
            continue
    return found


LOOPBACK = {"127.0.0.1", "::ffff:127.0.0.1"}


def _state(path: Path) -> list[str] | None:
    """What is in directory `path` (recursively), or None when it does not exist."""
    if not path.exists():
        return None
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


def _environment() -> dict[str, str]:
    """This process's environment, but for the variable pytest sets to the running test."""
    return {k: v for k, v in os.environ.items() if k != "PYTEST_CURRENT_TEST"}


class _Shared:
    """The session's instance and what was true before it started (see `ray_executor`)."""

    executor: ClassVar[Any] = None
    users: ClassVar[int] = 0
    before: ClassVar[dict[str, Any]] = {}


@pytest.fixture(scope="session")
def ray_executor():
    """A running `RayExecutor(num_workers=2)` on a local instance of 2 CPUs, for the session.

    Each test module imports this fixture, so pytest makes one per module; they share one
    executor (the first starts it, the last to finish stops it and checks what is left).
    """
    from assay.executors import RayExecutor

    if _Shared.users == 0:
        ray_home = Path.home() / ".ray"
        before = descendants()  # imports Ray, which sets RAY_CLIENT_MODE=0 on import
        _Shared.before = dict(ray_home=_state(ray_home), pids=before, environment=_environment())
        executor = RayExecutor(num_workers=2, num_cpus=2)
        executor.__enter__()
        _Shared.executor = executor
        session = executor._session
        assert session is not None and session.temporary is not None, session
        _Shared.before["temporary"] = temporary = Path(session.temporary)
        token = temporary / "home" / ".ray" / "auth_token"
        assert token.is_file(), f"Ray's auth token should be in the temporary HOME, at {token}"
        started = descendants() - before
        assert set(executor.worker_pids()) <= started, (executor.worker_pids(), started)
        addresses = listening(started | {os.getpid()})
        assert addresses, "the instance's processes should listen somewhere"
        ips = {ip for ips in addresses.values() for ip in ips}
        assert ips <= LOOPBACK, f"Ray's processes listen beyond loopback: {addresses}"
    _Shared.users += 1
    try:
        yield _Shared.executor
    finally:
        _Shared.users -= 1
        if _Shared.users == 0:
            _stop_and_check()


def _stop_and_check() -> None:
    before = _Shared.before
    started = descendants() - before["pids"]  # workers Ray restarted during the session too
    _Shared.executor.__exit__(None, None, None)
    _Shared.executor = None
    left = [pid for pid in sorted(started) if not gone(pid)]
    assert left == [], f"Ray processes left after shutdown: {left}"
    assert not before["temporary"].exists(), f"{before['temporary']} left after shutdown"
    ray_home = Path.home() / ".ray"
    assert _state(ray_home) == before["ray_home"], f"{ray_home} changed"
    changed = set(_environment().items()) ^ set(before["environment"].items())
    assert not changed, f"the environment changed: {sorted(changed)}"


# --- the child process of the test of a self-started instance ----------------------------------


def _twice(context: dict[str, Any], x: int) -> int:
    return 2 * x


def _child() -> dict[str, Any]:
    """Two runs in a row, each starting and stopping its own local instance; what was seen."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import ray

    from assay.cases import load_problem
    from assay.certify.sampling import block_maxima
    from assay.executors import RayExecutor

    report: dict[str, Any] = {"environment_kept": True, "runs": []}
    environment = _environment()
    toy = load_problem("toy")
    key = jax.random.key(5)
    local = block_maxima(toy, toy.design, key=key, blocks=6, block_size=10)
    for run in range(2):
        before = descendants()
        seen: dict[str, Any] = {}

        def look(
            done: int, *_: Any, seen: dict[str, Any] = seen, before: set[int] = before
        ) -> None:
            # `done`: simulations done, or a map result's index; sampling first reports 0 before
            # any task runs, so look at the second report of either kind.
            if not seen and done > 0:
                started = descendants() - before
                seen["started"] = sorted(started)
                seen["listening"] = listening(started | {os.getpid()})
                seen["temporary"] = [str(p) for p in Path(os.environ["TMPDIR"]).iterdir()]

        executor = RayExecutor(num_workers=1)
        if run == 0:
            # Without `with`: the call starts the instance and stops it when it returns.
            maxima = block_maxima(
                toy,
                toy.design,
                key=key,
                blocks=6,
                block_size=10,
                chunk_blocks=2,
                executor=executor,
                problem_spec="toy",
                progress=look,
            ).maxima
            seen["same_maxima"] = bool((maxima == local.maxima).all())
        else:
            with executor:
                seen["map"] = executor.map(_twice, [1, 2, 3], look)
        seen["initialized_after"] = ray.is_initialized()
        report["runs"].append(seen)
    report["environment_kept"] = _environment() == environment
    return report


if __name__ == "__main__":
    print(json.dumps(_child()))
