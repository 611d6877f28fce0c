"""DaskExecutor: block maxima on Dask workers equal the local ones to the bit, for a problem given
by its spec or built in memory (sent by cloudpickle), and every server stays on loopback.

Most tests share one in-process cluster (two workers of one thread, `processes=False`); one
starts the executor's own private cluster, whose worker is another process.
"""

import dataclasses
import os

import jax
import psutil
import pytest
from distributed import Client, LocalCluster

from assay.cases import load_problem
from assay.certify.sampling import block_maxima, slope_maxima
from assay.executors import DaskExecutor, Executor

LOOPBACK = {"127.0.0.1", "::ffff:127.0.0.1"}
RUN = dict(key=jax.random.key(6), blocks=6, block_size=20)


def listening(processes):
    """The IP addresses `processes` listen on."""
    found = set()
    for process in processes:
        for connection in process.net_connections(kind="inet"):
            if connection.status == psutil.CONN_LISTEN:
                found.add((process.pid, connection.laddr.ip, connection.laddr.port))
    return found


@pytest.fixture(scope="module")
def client():
    before = listening([psutil.Process()])
    with (
        LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=False,
            dashboard_address="127.0.0.1:0",
            worker_dashboard_address="127.0.0.1:0",
        ) as cluster,
        Client(cluster) as client,
    ):
        opened = listening([psutil.Process()]) - before
        assert opened and {ip for _, ip, _ in opened} <= LOOPBACK, opened
        yield client


@pytest.fixture(scope="module")
def toy():
    return load_problem("toy")


def _square(context, x):
    return x * x


def _refuse(context, x):
    raise ValueError(f"no {x}")


def test_map_runs_each_item_and_reports_as_it_goes(client):
    executor = DaskExecutor(client)
    assert isinstance(executor, Executor)
    assert executor.workers == 2 and executor.devices == 2
    seen = []
    assert executor.map(_square, [1, 2, 3], lambda index, value: seen.append((index, value))) == [
        1,
        4,
        9,
    ]
    assert sorted(seen) == [(0, 1), (1, 4), (2, 9)]
    with pytest.raises(ValueError, match="no 2"):
        executor.map(_refuse, [2])
    assert executor.describe() == f"dask (2 workers, {client.scheduler.address})"


def test_block_maxima_on_dask_equal_local_to_the_bit(client, toy):
    weight = 10.0
    scaled = dataclasses.replace(toy, cost=lambda trace: weight * toy.cost(trace))
    executor = DaskExecutor(client)
    for problem, spec in [(toy, "toy"), (scaled, None)]:  # loaded by the workers, or sent
        local = block_maxima(problem, problem.design, **RUN)
        remote = block_maxima(problem, problem.design, executor=executor, problem_spec=spec, **RUN)
        assert remote.maxima.tobytes() == local.maxima.tobytes()
        assert remote.top.tobytes() == local.top.tobytes()
        assert remote.executor.startswith("dask (2 workers")
    slopes = dict(vary=["noise"], nominal={"initial_state": 1.0}, **RUN)
    local = slope_maxima(scaled, scaled.design, **slopes)
    remote = slope_maxima(scaled, scaled.design, executor=executor, **slopes)
    assert remote.maxima.tobytes() == local.maxima.tobytes()


def test_a_spec_that_loads_another_problem_is_refused(client, toy):
    frozen = toy.freeze(initial_state=1.0)
    with pytest.raises(ValueError, match="loads a problem that differs") as error:
        block_maxima(
            frozen, frozen.design, executor=DaskExecutor(client), problem_spec="toy", **RUN
        )
    assert "frozen names: the caller's problem freezes ['initial_state']" in str(error.value)


def test_a_private_cluster_runs_a_problem_built_in_memory_in_another_process(toy):
    weight = 10.0
    scaled = dataclasses.replace(toy, cost=lambda trace: weight * toy.cost(trace))
    local = block_maxima(scaled, scaled.design, **RUN)
    environment = dict(os.environ)
    here = psutil.Process()
    before = {child.pid for child in here.children(recursive=True)}
    with DaskExecutor(num_workers=1) as executor:
        remote = block_maxima(scaled, scaled.design, executor=executor, **RUN)
        # (multiprocessing's resource tracker, started with the first spawned process, lives
        # as long as this process: it is not the cluster's)
        started = [
            child
            for child in here.children(recursive=True)
            if child.pid not in before and "resource_tracker" not in " ".join(child.cmdline())
        ]
        assert started, "the private cluster's worker should be a process of its own"
        addresses = {ip for _, ip, _ in listening([here, *started])}
        assert addresses and addresses <= LOOPBACK, addresses
        assert executor.describe() == "dask (1 workers, local)"
    assert remote.maxima.tobytes() == local.maxima.tobytes()
    assert remote.top.tobytes() == local.top.tobytes()
    _, alive = psutil.wait_procs(started, timeout=30)
    assert alive == [], f"processes left after the cluster closed: {alive}"
    assert dict(os.environ) == environment


def test_bad_arguments():
    with pytest.raises(ValueError, match=r"client must be a distributed\.Client"):
        DaskExecutor(3)
    with pytest.raises(ValueError, match="num_workers must be an integer >= 1, got 0"):
        DaskExecutor(num_workers=0)
    with pytest.raises(ValueError, match="num_workers sizes the private local cluster"):
        DaskExecutor("tcp://127.0.0.1:8786", num_workers=2)


def test_the_command_line_certifies_on_a_dask_scheduler(client, tmp_path, capsys):
    # `--executor dask --address ADDRESS` reaches a running scheduler; the certificate's
    # maxima equal the in-process ones to the bit and it names the executor.
    import json

    from assay.cli import main

    tiny = ["--blocks", "20", "--block-size", "10", "--holdout", "0", "--quiet"]
    here, there = tmp_path / "here", tmp_path / "there"
    assert main(["certify", "toy", *tiny, "--out", str(here)]) == 0
    address = client.scheduler.address
    assert (
        main(
            [
                "certify",
                "toy",
                *tiny,
                "--out",
                str(there),
                "--executor",
                "dask",
                "--address",
                address,
            ]
        )
        == 0
    )
    capsys.readouterr()
    local, remote = (
        json.loads((folder / "certificate-worst-case.json").read_text()) for folder in (here, there)
    )
    assert remote["maxima"] == local["maxima"]
    assert remote["provenance"]["executor"].startswith("dask (2 workers")
