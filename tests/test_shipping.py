"""How a task's problem travels (`assay.shipping`), tested in this process: pickling a
`TaskProblem` is what an executor does to send a task, so `pickle.loads(pickle.dumps(...))` gives
what a worker gets. The same paths on real Ray and Dask workers: `tests/test_executors.py`,
`tests/test_dask_executor.py`."""

import copy
import dataclasses
import pickle
import threading

import cloudpickle
import jax
import numpy as np
import pytest

from assay.cases import load_problem
from assay.certify.block_task import BlockTask, compute_blocks
from assay.certify.planning import BlockJob, Layout
from assay.shipping import TaskProblem, _by_reference, _PickledProblem, check_problem_spec

PROBLEM_FILE = """
import jax.numpy as jnp
import numpyro.distributions as dist
import assay

def simulate(theta, phi):
    return theta[0] * phi["a"]

def make():
    return assay.DesignProblem(
        jnp.array([1.0]), exogenous={"a": dist.Normal(0.0, 1.0)}, simulate=simulate,
        cost=lambda trace: trace**2,
    )
"""


@pytest.fixture(scope="module")
def toy():
    return load_problem("toy")


def travel(source):
    """What a worker in another process gets for `source`."""
    return pickle.loads(pickle.dumps(source))


def blocks(source, context=None):
    key = jax.random.key(3)
    task = BlockTask(
        source,
        BlockJob("worst-case", "cost", 20),
        Layout(None),
        np.array([0.7]),
        np.asarray(jax.random.key_data(key)),
        str(jax.random.key_impl(key)),
        np.arange(4, dtype=np.uint32),
        1,
    )
    return compute_blocks({} if context is None else context, task)


def test_a_pickled_problem_computes_the_same_blocks(toy):
    weight = 3.0
    scaled = dataclasses.replace(toy, cost=lambda trace: weight * toy.cost(trace))
    source = TaskProblem(scaled)
    arrived = travel(source)
    assert isinstance(arrived, _PickledProblem)
    context = {}
    copy_ = arrived.problem(context)
    assert copy_ is not scaled and arrived.problem(context) is copy_  # unpickled once
    for here, there in zip(blocks(source), blocks(arrived, context), strict=True):
        assert here.tobytes() == there.tobytes()


def test_functions_of_importable_modules_travel_by_name(toy, tmp_path):
    assert _by_reference(toy) == {
        "simulate": True,  # assay.cases.toy.simulate
        "cost": True,
        "metrics": {"peak": False},  # a lambda
        "sampler": False,  # none
        "constraints": False,
    }
    path = tmp_path / "by_value.py"
    path.write_text(PROBLEM_FILE)
    from_file = load_problem(f"{path}:make")
    # Loaded under a name no other process can import: by value, and so not compared.
    assert _by_reference(from_file)["simulate"] is False
    registered = set(cloudpickle.list_registry_pickle_by_value())
    arrived = travel(TaskProblem(from_file))
    assert set(cloudpickle.list_registry_pickle_by_value()) == registered  # left as it was
    payload = pickle.loads(arrived.payload)
    assert payload.simulate is not from_file.simulate
    assert payload.simulate.__module__ == from_file.simulate.__module__


def _tampered(arrived, *path, value="changed"):
    fingerprint = copy.deepcopy(arrived.fingerprint)
    entry = fingerprint["parts"]
    for name in path[:-1]:
        entry = entry[name]
    entry[path[-1]] = value
    fingerprint["digest"] = "another"
    return _PickledProblem(arrived.payload, fingerprint, arrived.by_reference)


def test_a_worker_refuses_a_problem_that_differs_there(toy):
    arrived = travel(TaskProblem(toy.freeze(initial_state=1.0)))
    frozen = _tampered(arrived, "frozen", value={})
    with pytest.raises(ValueError, match="the problem sent to a worker is not the caller's") as e:
        frozen.problem({})
    assert "frozen names: the caller's problem freezes []" in str(e.value)
    assert "install the same versions on every worker" in str(e.value)
    # The simulator travels by name: the worker imports it, and its identity is compared.
    simulator = _tampered(arrived, "code", "simulate", "source", value="another source")
    with pytest.raises(ValueError, match="the simulator"):
        simulator.problem({})
    # A lambda travels by value: it is the caller's own code, so it is not compared.
    metric = _tampered(arrived, "code", "metrics", "peak", value={"name": "elsewhere"})
    assert metric.problem({}).name == "toy"


def test_a_problem_that_cannot_travel_says_what_to_do(toy):
    lock = threading.Lock()

    def cost(trace):
        with lock:
            return toy.cost(trace)

    with pytest.raises(ValueError, match=r"cannot be pickled .*pass problem_spec"):
        pickle.dumps(TaskProblem(dataclasses.replace(toy, cost=cost)))
    arrived = travel(TaskProblem(toy))
    broken = _PickledProblem(b"not a pickle", arrived.fingerprint, arrived.by_reference)
    with pytest.raises(ValueError, match=r"could not unpickle .*Install the same code"):
        broken.problem({})


def test_with_a_spec_the_worker_loads_the_problem(toy):
    frozen = toy.freeze(initial_state=1.0)
    arrived = travel(TaskProblem(frozen, "toy", {"initial_state": 1.0}))
    context = {}
    loaded = arrived.problem(context)
    assert loaded is not frozen and loaded.frozen == {"initial_state": 1.0}
    assert arrived.problem(context) is loaded
    # The same spec for a problem with a name frozen in memory only: refused.
    with pytest.raises(ValueError, match="loads a problem that differs") as error:
        travel(TaskProblem(frozen, "toy")).problem({})
    assert "pass no problem_spec" in str(error.value)


def test_problem_specs_are_checked(tmp_path):
    path = tmp_path / "p.py"
    assert check_problem_spec("toy") == ("toy", {})
    assert check_problem_spec((f"{tmp_path}/../{tmp_path.name}/p.py:make", {"a": 1})) == (
        f"{path}:make",
        {"a": 1},
    )
    with pytest.raises(ValueError, match="problem_spec must be a spec string"):
        check_problem_spec(("toy", 3))
