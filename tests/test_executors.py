"""Executors: a certificate on Ray equals the local one to the bit, whether the workers load the
problem from its spec or receive it built in memory; it survives a killed worker, resumes from
its store, and a local Ray instance stays on loopback and leaves nothing behind.

Every Ray test but one shares the session's instance (`ray_executor`, from `tests/_ray.py`);
the test of a run that starts and stops its own instance runs it in a child process.
"""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np
import pytest

import _ray  # tests/_ray.py (pytest puts tests/ on the path)
import assay.executors.ray
from assay.cases import load_problem
from assay.certify.certificate import certify, sensitivity
from assay.certify.coverage import coverage_study
from assay.certify.sampling import block_maxima, slope_maxima
from assay.executors import Executor, LocalExecutor, RayExecutor

ray_executor = _ray.ray_executor  # the session's Ray instance (a fixture)

SIZES = dict(blocks=12, block_size=20, holdout=5)


@pytest.fixture(scope="module")
def toy():
    return load_problem("toy")


def test_local_executor_is_the_default(toy):
    key = jax.random.key(3)
    plain = certify(toy, toy.design, key=key, **SIZES)
    local = certify(toy, toy.design, key=key, executor=LocalExecutor(), **SIZES)
    assert np.array_equal(plain.maxima, local.maxima)
    assert plain.bound == local.bound
    assert local.provenance["executor"] == "local"
    assert LocalExecutor().map(lambda context, x: x + 1, [1, 2]) == [2, 3]
    assert isinstance(LocalExecutor(), Executor) and isinstance(RayExecutor(), Executor)


def test_bad_arguments(toy):
    with pytest.raises(ValueError, match="num_workers must be an integer >= 1, got 0"):
        RayExecutor(num_workers=0)
    with pytest.raises(ValueError, match="address must be None"):
        RayExecutor(address="")
    with pytest.raises(ValueError, match="temp_dir must be an existing directory"):
        RayExecutor(temp_dir="/no/such/directory")
    with pytest.raises(ValueError, match="problem_spec must be a spec string"):
        block_maxima(
            toy, toy.design, key=jax.random.key(0), blocks=2, block_size=2, problem_spec=("toy", 3)
        )
    with pytest.raises(ValueError, match="executor must be None or an assay executor"):
        block_maxima(toy, toy.design, key=jax.random.key(0), blocks=2, block_size=2, executor=3)
    with pytest.raises(ValueError, match="the executor is not running"):
        RayExecutor().worker_pids()


def test_certificate_on_ray_equals_local_to_the_bit(ray_executor, toy):
    key = jax.random.key(7)
    local = certify(toy, toy.design, key=key, **SIZES)
    remote = certify(toy, toy.design, key=key, executor=ray_executor, problem_spec="toy", **SIZES)
    assert np.array_equal(local.maxima, remote.maxima)
    assert np.array_equal(local.holdout_maxima, remote.holdout_maxima)
    assert remote.bound == local.bound
    assert remote.bounds == local.bounds
    assert remote.provenance["executor"] == "ray (2 workers, local)"

    slope = dict(key=key, vary=["noise"], nominal={"initial_state": 1.0}, **SIZES)
    local_slopes = sensitivity(toy, toy.design, **slope)
    remote_slopes = sensitivity(
        toy, toy.design, executor=ray_executor, problem_spec=("toy", {}), **slope
    )
    assert np.array_equal(local_slopes.maxima, remote_slopes.maxima)
    assert remote_slopes.bound == local_slopes.bound


def test_the_agv_certificate_on_ray_equals_local_to_the_bit(ray_executor):
    # The case the issue is about: a scan-based simulation with an EKF, float32 noise draws.
    agv = load_problem("agv")
    run = dict(key=jax.random.key(1), metric="max_estimation_error", blocks=10, block_size=20)
    local = certify(agv, agv.design, holdout=5, **run)
    remote = certify(agv, agv.design, holdout=5, executor=ray_executor, problem_spec="agv", **run)
    assert np.array_equal(local.maxima, remote.maxima)
    assert np.array_equal(local.holdout_maxima, remote.holdout_maxima)
    assert remote.bound == local.bound


def test_single_precision_travels_to_the_workers(ray_executor):
    agv = load_problem("agv")
    run = dict(key=jax.random.key(2), metric="max_estimation_error", blocks=4, block_size=20)
    local = block_maxima(agv, agv.design, precision="single", **run)
    remote = block_maxima(
        agv, agv.design, precision="single", executor=ray_executor, problem_spec="agv", **run
    )
    assert remote.precision == "single"
    assert np.array_equal(local.maxima, remote.maxima)
    assert local.top.tobytes() == remote.top.tobytes()
    double = block_maxima(agv, agv.design, **run)
    assert not np.array_equal(double.maxima, remote.maxima)


def test_top_values_on_ray_equal_local_to_the_bit(ray_executor, toy):
    key = jax.random.key(5)
    run = dict(key=key, blocks=6, block_size=20)
    local = block_maxima(toy, toy.design, **run)
    remote = block_maxima(toy, toy.design, executor=ray_executor, problem_spec="toy", **run)
    assert local.top.shape == (6, 16)
    assert local.top.tobytes() == remote.top.tobytes()
    slopes = dict(vary=["noise"], nominal={"initial_state": 1.0}, **run)
    local_slopes = slope_maxima(toy, toy.design, **slopes)
    remote_slopes = slope_maxima(
        toy, toy.design, executor=ray_executor, problem_spec="toy", **slopes
    )
    assert local_slopes.top.tobytes() == remote_slopes.top.tobytes()


def test_a_spec_that_loads_another_problem_is_refused(ray_executor, toy):
    """The workers compare the fingerprint of the problem they load with the caller's, on every
    task: a problem changed in memory is refused, even after the spec's own problem ran."""
    run = dict(key=jax.random.key(0), blocks=10, block_size=5, executor=ray_executor)
    block_maxima(toy, toy.design, problem_spec="toy", **run)  # compiles the workers' chunk
    scaled = dataclasses.replace(toy, cost=lambda trace: 100.0 * toy.cost(trace))
    frozen = toy.freeze(initial_state=1.0)
    for problem, difference in [
        (scaled, "the cost: the caller's problem has test_executors."),
        (frozen, "frozen names: the caller's problem freezes ['initial_state']"),
    ]:
        with pytest.raises(ValueError, match="loads a problem that differs") as error:
            certify(problem, problem.design, problem_spec="toy", **run)
        assert difference in str(error.value)
        assert "must build exactly the problem passed in" in str(error.value)


PROBLEM_FILE = """
import jax.numpy as jnp
import numpyro.distributions as dist
import assay

def simulate(theta, phi):
    return theta[0] * phi["a"] + jnp.sin(phi["b"])

def make(scale=1.0):
    return assay.DesignProblem(
        jnp.array([1.0]),
        exogenous={"a": dist.Normal(0.0, scale), "b": dist.Uniform(0.0, 3.0)},
        simulate=simulate,
        cost=lambda trace: trace**2,
    )
"""


def test_a_problem_built_in_memory_travels_to_the_workers(ray_executor, toy, tmp_path):
    """Without a spec the problem goes to the workers by cloudpickle, and their maxima are the
    local ones to the bit: a cost changed in memory (a closure), a frozen name, and a problem
    from a file whose module the workers cannot import by name (its functions go by value)."""
    weight = 100.0
    scaled = dataclasses.replace(toy, cost=lambda trace: weight * toy.cost(trace))
    frozen = toy.freeze(initial_state=1.0)
    path = tmp_path / "shipped_problem.py"
    path.write_text(PROBLEM_FILE)
    from_file = load_problem(f"{path}:make", scale=2.0)
    run = dict(key=jax.random.key(4), blocks=6, block_size=20)
    for problem in (scaled, frozen, from_file):
        local = block_maxima(problem, problem.design, **run)
        remote = block_maxima(problem, problem.design, executor=ray_executor, **run)
        assert remote.maxima.tobytes() == local.maxima.tobytes(), problem.name
        assert remote.top.tobytes() == local.top.tobytes(), problem.name
        assert remote.problem_fingerprint == local.problem_fingerprint
    slopes = dict(vary=["noise"], nominal={"initial_state": 1.0}, **run)
    local_slopes = slope_maxima(scaled, scaled.design, **slopes)
    remote_slopes = slope_maxima(scaled, scaled.design, executor=ray_executor, **slopes)
    assert remote_slopes.maxima.tobytes() == local_slopes.maxima.tobytes()


def test_a_killed_worker_changes_nothing(ray_executor, toy, tmp_path):
    key = jax.random.key(11)
    local = certify(toy, toy.design, key=key, blocks=40, block_size=20, holdout=0)
    before = ray_executor.worker_pids()
    killed = []

    def kill_a_worker(done, total):
        if not killed and done > 0:
            os.kill(before[0], signal.SIGKILL)
            killed.append(before[0])

    store = tmp_path / "maxima.npz"
    remote = certify(
        toy,
        toy.design,
        key=key,
        blocks=40,
        block_size=20,
        holdout=0,
        chunk_blocks=2,
        executor=ray_executor,
        problem_spec="toy",
        store=store,
        progress=kill_a_worker,
    )
    assert killed and _ray.gone(killed[0])
    after = ray_executor.worker_pids()
    assert after[0] != before[0] and after[1] == before[1]  # Ray restarted the killed worker
    assert np.array_equal(remote.maxima, local.maxima)
    assert remote.bound == local.bound
    with np.load(store) as saved:
        assert np.array_equal(saved["maxima"], local.maxima)
    again = block_maxima(toy, toy.design, key=key, blocks=40, block_size=20, store=store)
    assert again.resumed_blocks == 40


def test_a_stopped_run_resumes_from_its_store(ray_executor, toy, tmp_path):
    key = jax.random.key(12)
    local = block_maxima(toy, toy.design, key=key, blocks=30, block_size=20)
    store = tmp_path / "maxima.npz"

    def stop(done, total):
        # Ray returns tasks in any order and the store keeps the contiguous prefix of finished
        # blocks, so stop as soon as some prefix has been saved (not after a fixed number of
        # results, which under load could all lie past a block still running).
        if store.exists():
            raise KeyboardInterrupt

    run = dict(
        key=key,
        blocks=30,
        block_size=20,
        chunk_blocks=2,
        store=store,
        executor=ray_executor,
        problem_spec="toy",
    )
    with pytest.raises(KeyboardInterrupt):
        block_maxima(toy, toy.design, progress=stop, **run)
    with np.load(store) as saved:
        stored, stored_top = saved["maxima"], saved["top"]
    assert 0 < len(stored) < 30
    assert np.array_equal(stored, local.maxima[: len(stored)])
    assert stored_top.tobytes() == local.top[: len(stored)].tobytes()
    resumed = block_maxima(toy, toy.design, **run)
    assert resumed.resumed_blocks == len(stored)
    assert np.array_equal(resumed.maxima, local.maxima)
    assert resumed.top.tobytes() == local.top.tobytes()


def test_coverage_on_ray_equals_local(ray_executor):
    study = dict(key=jax.random.key(2), block_size=10, blocks=20, repetitions=6, rules=("paper",))
    local = coverage_study("gev0", **study)
    remote = coverage_study("gev0", executor=ray_executor, **study)
    assert remote.to_dict() == local.to_dict()


def test_workers_that_cannot_start_are_an_error_not_a_hang(ray_executor, monkeypatch):
    # The session's two workers hold both CPUs of its instance: a third cannot be placed.
    monkeypatch.setattr(assay.executors.ray, "_WORKER_START_TIMEOUT_S", 2.0)
    with pytest.raises(RuntimeError, match=r"1 Ray workers \(one CPU each\) did not start"):
        RayExecutor(num_workers=1).map(lambda context, x: x, [1])
    assert ray_executor.map(lambda context, x: -x, [4, 5]) == [-4, -5]  # still serving


def test_an_address_while_connected_is_refused(ray_executor):
    with pytest.raises(ValueError, match="Ray is already initialized in this process"):
        RayExecutor(address="auto").map(lambda context, x: x, [1])


@pytest.mark.slow
def test_a_run_starts_its_own_instance_and_cleans_up():
    # A child process, so that its instances do not meet the session's. HOME and TMPDIR are
    # fresh directories (short: Ray puts Unix sockets under TMPDIR), so "nothing left" is exact.
    with tempfile.TemporaryDirectory(prefix="t") as scratch:
        home, tmp = Path(scratch, "home"), Path(scratch, "tmp")
        home.mkdir()
        tmp.mkdir()
        environment = dict(os.environ, HOME=str(home), TMPDIR=str(tmp))
        environment.pop("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", None)
        child = subprocess.run(
            [sys.executable, str(Path(__file__).with_name("_ray.py"))],
            env=environment,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert child.returncode == 0, child.stderr[-3000:]
        report = json.loads(child.stdout.strip().splitlines()[-1])
        assert list(home.iterdir()) == []
        assert list(tmp.iterdir()) == []
    first, second = report["runs"]
    assert first["same_maxima"] is True
    assert second["map"] == [2, 4, 6]
    for run in report["runs"]:
        assert run["started"], "the run should have started Ray processes"
        addresses = {ip for ips in run["listening"].values() for ip in ips}
        assert addresses and addresses <= _ray.LOOPBACK, run["listening"]
        [temporary] = run["temporary"]  # the instance's files, under TMPDIR while it ran
        assert Path(temporary).name.startswith("assay-ray-")
        assert run["initialized_after"] is False
        assert [pid for pid in run["started"] if not _ray.gone(pid)] == []
    assert report["environment_kept"] is True
