"""The problem fingerprint: what changes it, what it says, and where it is written and checked.

Design files (`assay.runs`), optimizer checkpoints and certificates are tested here; the block
maxima store in `tests/certify/test_sampling.py` and the Ray workers in `tests/test_executors.py`.
"""

import dataclasses
import functools
import hashlib
import json
import logging
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

from assay.cases import load_problem
from assay.certify.certificate import certify
from assay.certify.sampling import design_hash as sampling_design_hash
from assay.distributions import SinglePrecisionNormal
from assay.fingerprint import (
    CODE_PARTS,
    design_hash,
    differing_parts,
    fingerprint_differences,
    fingerprint_digest,
    problem_fingerprint,
    x64_hint,
)
from assay.objective import ObjectiveTerms
from assay.optimize.evaluator import Evaluator
from assay.problem import DesignProblem
from assay.runs import load_design, read_design, save_design

DESIGN = {"gains": jnp.array([1.0, 2.0]), "kd": jnp.array(0.5)}


def simulate(theta, phi):
    return theta["gains"] * phi["a"] + theta["kd"]


def cost(trace):
    return jnp.sum(trace**2)


def peak(trace):
    return jnp.max(jnp.abs(trace))


def weighted(trace, weight):
    return weight * jnp.sum(trace)


def make(**changes):
    """The problem of these tests; `changes` replace its fields."""
    fields = dict(
        design=DESIGN,
        exogenous={"a": dist.Normal(0.0, 1.0)},
        simulate=simulate,
        cost=cost,
        metrics={"peak": peak},
    )
    return DesignProblem(**(fields | changes))


def words(a, b):
    return "; ".join(fingerprint_differences(problem_fingerprint(a), problem_fingerprint(b)))


def parts(a, b):
    return differing_parts(problem_fingerprint(a), problem_fingerprint(b))


# --- the fingerprint ----------------------------------------------------------------------------


def test_the_fingerprint_is_json_and_its_digest_is_of_its_parts():
    record = problem_fingerprint(make())
    assert json.loads(json.dumps(record, allow_nan=False)) == record
    assert record["digest"] == fingerprint_digest(record["parts"])
    code = record["parts"]["code"]
    assert code["simulate"]["name"] == "test_fingerprint.simulate"
    assert code["simulate"]["file"] == "test_fingerprint.py"
    assert code["sampler"] is None and code["constraints"] is None
    assert record["parts"]["metrics"] == ["cost", "peak"]
    # the label and the initial design's values are not part of it
    same = make(design={"gains": jnp.array([3.0, 4.0]), "kd": jnp.array(0.0)})
    assert problem_fingerprint(dataclasses.replace(same, name="other")) == record
    # a problem built again, with new function objects, has the same fingerprint
    assert problem_fingerprint(load_problem("toy")) == problem_fingerprint(load_problem("toy"))


def test_the_same_code_has_the_same_fingerprint_in_another_process(tmp_path):
    """Another hash seed (the module name of a `file.py:factory` spec depends on it), and the
    problem file run as a script (`__main__`): both name the code by the file's stem."""
    path = tmp_path / "robot.py"
    path.write_text(
        textwrap.dedent(
            """
            import jax
            import jax.numpy as jnp
            import numpyro.distributions as dist
            import assay

            def make(scale=2.0):
                return assay.DesignProblem(
                    jnp.array([0.5]),
                    exogenous={"noise": dist.Normal(0.0, 0.1)},
                    simulate=lambda theta, phi: scale * theta[0] + phi["noise"],
                    cost=lambda x: x**2,
                )

            if __name__ == "__main__":
                import json
                from assay.cases import load_problem
                from assay.fingerprint import problem_fingerprint

                jax.config.update("jax_enable_x64", True)
                print(json.dumps([
                    problem_fingerprint(make())["digest"],
                    problem_fingerprint(load_problem("agv", variant="paper"))["digest"],
                ]))
            """
        )
    )
    environment = dict(os.environ, PYTHONHASHSEED="12345")
    output = subprocess.run(
        [sys.executable, str(path)], capture_output=True, text=True, env=environment, check=True
    ).stdout
    there = json.loads(output.strip().splitlines()[-1])
    here = [
        problem_fingerprint(load_problem(f"{path}:make"))["digest"],
        problem_fingerprint(load_problem("agv", variant="paper"))["digest"],
    ]
    assert there == here
    other = problem_fingerprint(load_problem(f"{path}:make", scale=3.0))
    assert other["digest"] != here[0]


@pytest.mark.parametrize(
    ("change", "part", "phrase"),
    [
        (dict(exogenous={"a": dist.Normal(0.0, 2.0)}), "exogenous", "the parameters of 'a'"),
        (dict(exogenous={"a": dist.Uniform(0.0, 1.0)}), "exogenous", "the distribution of 'a'"),
        (
            dict(exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Normal(0.0, 1.0)}),
            "exogenous",
            "exogenous names: the file has ['a'], this problem has ['a', 'b']",
        ),
        (
            dict(exogenous={"a": dist.Normal(jnp.zeros(2), 1.0)}),
            "exogenous",
            "the shape of 'a'",
        ),
        (
            dict(design={"gains": jnp.array([1.0, 2.0, 3.0]), "kd": jnp.array(0.5)}),
            "design",
            "the design's structure",
        ),
        (dict(design_names=("g0", "g1", "kd")), "design", "the design's entry names"),
        (
            dict(design={"gains": jnp.array([1.0, 2.0], jnp.float32), "kd": jnp.array(0.5)}),
            "design",
            "the design's dtypes: the file has float64, this problem has float32, float64",
        ),
        (dict(frozen={"a": 0.5}), "frozen", "frozen names"),
        (dict(lower={"gains": jnp.zeros(2), "kd": None}), "bounds", "the design's lower bounds"),
        (dict(metrics={}), "metrics", "metric names: the file has ['cost', 'peak']"),
        (dict(cost=peak), "code", "the cost: the file has test_fingerprint.cost"),
        (dict(constraints=lambda theta: theta["kd"]), "code", "this problem has the constraints"),
    ],
)
def test_what_changes_the_fingerprint_and_what_the_difference_says(change, part, phrase):
    changed = make(**change)
    assert part in parts(make(), changed)
    assert phrase in words(make(), changed)


def test_a_distribution_counts_by_its_parameters():
    # the draws of this distribution are float32, its parameters are what is compared
    one, two = SinglePrecisionNormal(0.0, 1.0), SinglePrecisionNormal(0.0, 2.0)
    assert parts(make(exogenous={"a": one}), make(exogenous={"a": one})) == []
    assert parts(make(exogenous={"a": one}), make(exogenous={"a": two})) == ["exogenous"]
    assert "SinglePrecisionNormal differ" in words(
        make(exogenous={"a": one}), make(exogenous={"a": two})
    )


def test_a_distribution_counts_by_name_not_by_numpyros_flattening_order(monkeypatch):
    """NumPyro flattens a distribution in the order of a set of field names, which differs
    between processes (hash seeds): a worker's fingerprint must not depend on it."""
    problem = make(exogenous={"a": dist.Normal(1.0, 2.0).expand([3]).to_event(1)})
    before = problem_fingerprint(problem)
    order = jax.tree_util.tree_leaves(dist.Normal(1.0, 2.0))
    fields = dist.Normal.gather_pytree_data_fields()
    monkeypatch.setattr(
        dist.Normal, "gather_pytree_data_fields", classmethod(lambda cls: fields[::-1])
    )
    assert jax.tree_util.tree_leaves(dist.Normal(1.0, 2.0)) == order[::-1]
    again = make(exogenous={"a": dist.Normal(1.0, 2.0).expand([3]).to_event(1)})
    assert problem_fingerprint(again) == before


def test_a_difference_in_dtypes_comes_with_the_x64_advice():
    single = make(design={"gains": jnp.array([1.0, 2.0], jnp.float32), "kd": jnp.array(0.5)})
    differences = fingerprint_differences(problem_fingerprint(make()), problem_fingerprint(single))
    assert "jax_enable_x64" in x64_hint(differences)
    assert (
        x64_hint(
            fingerprint_differences(
                problem_fingerprint(make()), problem_fingerprint(make(cost=peak))
            )
        )
        == ""
    )


def scaled(k):
    return lambda trace: k * jnp.sum(trace)


def composed(f):
    def composition(trace):
        return f(trace) + 1.0

    return composition


def test_captured_values_count_by_value():
    # closures: numbers, arrays, nested functions
    assert parts(make(cost=scaled(1.0)), make(cost=scaled(1.0))) == []
    assert parts(make(cost=scaled(1.0)), make(cost=scaled(2.0))) == ["code"]
    assert (
        "the cost's code (test_fingerprint.scaled.<locals>.<lambda>) differs: the value it "
        "captures (k)" in words(make(cost=scaled(1.0)), make(cost=scaled(2.0)))
    )
    assert parts(make(cost=scaled(np.ones(3))), make(cost=scaled(np.ones(3)))) == []
    assert parts(make(cost=scaled(np.ones(3))), make(cost=scaled(2 * np.ones(3)))) == ["code"]
    assert parts(make(cost=composed(cost)), make(cost=composed(cost))) == []
    assert "captures (f)" in words(make(cost=composed(cost)), make(cost=composed(peak)))
    # functools.partial, default arguments
    one, two = functools.partial(weighted, weight=1.0), functools.partial(weighted, weight=2.0)
    assert parts(make(cost=one), make(cost=functools.partial(weighted, weight=1.0))) == []
    assert "partial keywords" in words(make(cost=one), make(cost=two))
    default_one = make(cost=lambda trace, w=1.0: w * jnp.sum(trace))
    default_two = make(cost=lambda trace, w=2.0: w * jnp.sum(trace))
    assert "captures (w)" in words(default_one, default_two)
    # a jitted function is the function it wraps
    assert parts(make(cost=jax.jit(cost)), make()) == []


def test_the_agv_variants_differ_only_by_the_flags_their_simulator_captures():
    corrected, paper = load_problem("agv"), load_problem("agv", variant="paper")
    assert differing_parts(problem_fingerprint(corrected), problem_fingerprint(paper)) == ["code"]
    assert fingerprint_differences(problem_fingerprint(corrected), problem_fingerprint(paper)) == [
        "the simulator's code (assay.cases.agv.problem.<locals>.simulate_variant) differs: "
        "the value it captures (flags)"
    ]


def test_code_without_source_counts_by_its_bytecode():
    def prompt_cost(factor):
        namespace = {}
        exec(
            compile(f"def cost(trace):\n    return {factor} * trace\n", "<stdin>", "exec"),
            namespace,
        )
        return namespace["cost"]

    identity = problem_fingerprint(make(cost=prompt_cost(2.0)))["parts"]["code"]["cost"]
    assert identity["source"].startswith("bytecode:")
    assert parts(make(cost=prompt_cost(2.0)), make(cost=prompt_cost(2.0))) == []
    assert parts(make(cost=prompt_cost(2.0)), make(cost=prompt_cost(3.0))) == ["code"]


def test_there_is_one_design_hash_and_its_values_did_not_change():
    assert sampling_design_hash is design_hash
    expected = hashlib.sha256(np.array([1.0, 2.0, 0.5]).tobytes()).hexdigest()
    assert design_hash(make(), DESIGN) == expected


# --- design files -------------------------------------------------------------------------------


@pytest.fixture
def saved(tmp_path):
    """A design file of `make()` holding gains (0.1, 1/3) and kd -1e-300; returns its path."""
    path = tmp_path / "design.json"
    design = {"gains": jnp.array([0.1, 1.0 / 3.0]), "kd": jnp.array(-1e-300)}
    save_design(path, make(), design, "robot.py:make", {"option": 1})
    return path


def edit(path, change):
    record = json.loads(path.read_text())
    change(record)
    path.write_text(json.dumps(record))


def test_a_design_file_holds_its_entries_by_name_in_exact_float64(saved):
    record = json.loads(saved.read_text())
    assert record["entries"] == {"gains[0]": 0.1, "gains[1]": 1.0 / 3.0, "kd": -1e-300}
    assert record["problem_fingerprint"] == problem_fingerprint(make())
    found = read_design(saved, make())
    assert found.checked and found.code_changes == ()
    assert (found.case, found.options) == ("robot.py:make", {"option": 1})
    assert found.design["gains"].tolist() == [0.1, 1.0 / 3.0]
    assert found.design["kd"].tolist() == -1e-300


def test_entries_are_what_is_read(saved):
    def set_kd(record):
        record["entries"]["kd"] = 10
        for copy in ("flat", "design", "sha256"):
            del record[copy]

    edit(saved, set_kd)
    assert float(load_design(saved, make())["kd"]) == 10.0


@pytest.mark.parametrize(
    ("change", "phrase"),
    [
        # the edit: the nested design changed, the rest kept
        (lambda r: r["design"].update(kd=10), "'design' has kd=10.0 where 'entries' has -1e-300"),
        (
            lambda r: r["flat"].__setitem__(0, 0.2),
            "'flat' has gains[0]=0.2 where 'entries' has 0.1",
        ),
        (lambda r: r["entries"].update(kd=1.0), "'flat' has kd=-1e-300 where 'entries' has 1.0"),
        (lambda r: r.update(sha256="0" * 64), "'sha256' is not the hash of the 'entries' values"),
        (lambda r: r["design"].pop("kd"), "'design' does not hold this problem's 3 values"),
    ],
)
def test_a_copy_that_disagrees_with_the_entries_is_refused(saved, change, phrase):
    edit(saved, change)
    with pytest.raises(
        ValueError, match="its copies of the design disagree with 'entries'"
    ) as error:
        load_design(saved, make())
    assert phrase in str(error.value)
    assert "Edit 'entries' and delete the copies" in str(error.value)


def test_a_design_file_of_another_problem_is_refused(saved):
    # the same number of entries, another problem (another structure, other exogenous names)
    arm = make(
        design={"joints": jnp.array([0.0, 0.0, 0.0])},
        simulate=lambda theta, phi: theta["joints"] * phi["load"],
        exogenous={"load": dist.Normal(1.0, 0.1)},
    )
    with pytest.raises(ValueError, match="holds a design of another problem") as error:
        load_design(saved, arm)
    message = str(error.value)
    assert "written for 'robot.py:make'" in message
    assert "exogenous names: the file has ['a'], this problem has ['load']" in message
    assert "the design's structure" in message
    with pytest.raises(ValueError, match="another problem"):
        load_design(saved, make(exogenous={"a": dist.Normal(0.0, 2.0)}), allow_code_change=True)


def test_a_code_change_is_refused_unless_allowed(saved, caplog):
    changed = make(cost=scaled(100.0))
    with pytest.raises(ValueError, match="whose code differs from this one's") as error:
        load_design(saved, changed)
    assert "allow_code_change=True" in str(error.value)
    assert "the cost: the file has test_fingerprint.cost" in str(error.value)
    with caplog.at_level(logging.WARNING, logger="assay.design_file"):
        found = read_design(saved, changed, allow_code_change=True)
    assert found.code_changes and "the cost" in found.code_changes[0]
    assert "read although the code of its problem differs" in caplog.text
    assert set(CODE_PARTS) == {"code", "bounds"}


def test_entries_that_do_not_name_the_design_are_refused(saved):
    edit(saved, lambda r: r.update(entries={"gains[0]": 0.1, "gains[1]": 0.2, "kp": 0.5}))
    with pytest.raises(ValueError, match=r"missing \[kd\], unknown \[kp\]"):
        load_design(saved, make())
    edit(saved, lambda r: r.update(entries={"gains[0]": 0.1, "gains[1]": "0.2", "kd": 0.5}))
    with pytest.raises(ValueError, match=r"entries \[gains\[1\]\] are not numbers"):
        load_design(saved, make())


def test_a_file_without_its_fingerprint_is_read_by_name_with_a_warning(saved, caplog):
    edit(saved, lambda r: r.pop("problem_fingerprint"))
    with caplog.at_level(logging.WARNING, logger="assay.design_file"):
        found = read_design(saved, make())
    assert not found.checked
    assert "has no problem fingerprint" in caplog.text


def old_record(problem, design):
    """A design file as assay wrote it before fingerprints."""
    flat = np.asarray(problem.flatten(design), dtype=np.float64)
    return {
        "case": "robot.py:make",
        "options": {},
        "flat": flat.tolist(),
        "design": jax.tree_util.tree_map(lambda leaf: np.asarray(leaf).tolist(), design),
        "sha256": hashlib.sha256(flat.tobytes()).hexdigest(),
    }


def test_an_old_design_file_is_read_with_a_warning_when_consistent(tmp_path, caplog):
    path = tmp_path / "design.json"
    path.write_text(json.dumps(old_record(make(), DESIGN)))
    with caplog.at_level(logging.WARNING, logger="assay.design_file"):
        found = read_design(path, make())
    assert not found.checked and found.design["gains"].tolist() == [1.0, 2.0]
    assert "written by an older assay" in caplog.text
    # the edit on an old file: the nested design edited, flat not
    edit(path, lambda r: r["design"].update(kd=10))
    with pytest.raises(ValueError, match=r"'flat' has kd=0\.5 where 'design' has 10\.0"):
        load_design(path, make())
    # an old file of a problem with other keys, and one of another size
    path.write_text(json.dumps(old_record(make(), DESIGN) | {"design": {"joints": [0, 0, 0]}}))
    with pytest.raises(ValueError, match=r"another problem .*has no key 'gains'"):
        load_design(path, make())
    path.write_text(json.dumps({"flat": [1.0, 2.0]}))
    with pytest.raises(ValueError, match="holds 2 design values, but problem has 3"):
        load_design(path, make())


def test_files_that_are_not_design_files_are_refused(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_design(tmp_path / "missing.json", make())
    (tmp_path / "list.json").write_text("[1.0, 2.0, 0.5]")
    with pytest.raises(ValueError, match="not a design file written by assay"):
        load_design(tmp_path / "list.json", make())
    (tmp_path / "text.json").write_text("kd = 0.5")
    with pytest.raises(ValueError, match="not a design file written by assay"):
        load_design(tmp_path / "text.json", make())


# --- checkpoints and certificates ---------------------------------------------------------------


def evaluator(path, fingerprint):
    def function(flat, phis):
        value, zero = jnp.sum(flat**2), jnp.zeros(())
        terms = ObjectiveTerms(value, zero, jnp.stack([value, zero]), {"cost": phis["a"]})
        return value, 2.0 * flat, terms

    return Evaluator(
        function,
        lambda step: {"a": jnp.zeros(3)},
        np.zeros(2),
        {"method": "test"},
        path,
        lambda flat, phis: None,
        fingerprint=fingerprint,
    )


def test_a_checkpoint_of_another_problem_is_refused(tmp_path):
    path = tmp_path / "checkpoint.npz"
    first = evaluator(path, problem_fingerprint(make()))
    first(np.array([1.0, 2.0]))
    first.save()
    assert len(evaluator(path, problem_fingerprint(make())).replay) == 1
    with pytest.raises(ValueError, match="belongs to another run") as error:
        evaluator(path, problem_fingerprint(make(cost=peak)))
    assert "another problem: the cost: the checkpoint has test_fingerprint.cost" in str(error.value)
    assert "use another checkpoint path or delete it" in str(error.value)
    # a checkpoint saved without a fingerprint (an older assay) is refused by one with it
    old = tmp_path / "old.npz"
    unmarked = evaluator(old, None)
    unmarked(np.array([1.0, 2.0]))
    unmarked.save()
    with pytest.raises(ValueError, match="saved without a problem fingerprint"):
        evaluator(old, problem_fingerprint(make()))


def test_a_certificate_records_its_problems_fingerprint(key):
    problem = make()
    certificate = certify(problem, DESIGN, key=key, blocks=20, block_size=10)
    expected = problem_fingerprint(problem)
    assert certificate.provenance["problem_fingerprint"] == expected["digest"]
    assert certificate.provenance["problem_fingerprint_parts"] == expected["parts"]
    assert (
        json.loads(json.dumps(certificate.to_dict()))["provenance"]["problem_fingerprint"]
        == (expected["digest"])
    )
