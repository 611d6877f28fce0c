"""`assay.repair` and `assay repair`: rounds of failure search and design steps, checked alike
before and after, resumable from a checkpoint."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
import scipy.stats

import assay
from assay.cli import main
from assay.failure import Repair
from assay.runs import read_design


def _gain_problem() -> assay.DesignProblem:
    """A gain θ in [0.1, 3] that costs (θ - 1.5)² and fails when θ a > 2, a ~ N(0, 1): the
    failure probability 1 - Φ(2 / θ) falls as θ does, against the cost."""
    return assay.DesignProblem(
        jnp.array([1.5]),
        exogenous={"a": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: {"x": theta[0] * phi["a"], "theta": theta[0]},
        cost=lambda trace: (trace["theta"] - 1.5) ** 2,
        metrics={"x": lambda trace: trace["x"]},
        lower=jnp.array([0.1]),
        upper=jnp.array([3.0]),
    )


SMALL = dict(samples=64, chains=8, steps=60, simulations=20_000, certificate=False)
"""A repair small enough for a test: a search of 8 chains, checks of 20,000 runs."""


def _repair(problem, **options):
    settings = {"metric": "x", "threshold": 2.0, **SMALL, **options}
    return assay.repair(problem, problem.design, key=jax.random.key(0), **settings)


def test_repair_lowers_the_failure_rate_and_records_every_round():
    problem = _gain_problem()
    result = _repair(problem, rounds=3)
    assert [r.round for r in result.rounds] == [0, 1, 2]
    assert all(r.found > 0 for r in result.rounds)
    kept = [r.kept for r in result.rounds]
    assert kept == sorted(kept) and kept[0] <= 64  # failures accumulate, at most 64 a round
    assert all(r.objective_after <= r.objective_before for r in result.rounds)
    theta = float(result.design[0])
    assert 0.1 <= theta < 1.5  # the step trades cost for fewer failures, inside the bounds
    # Both checks are exact intervals on the same 20,000 fresh runs: each holds its design's
    # true probability 1 - Φ(2 / θ) (an event of probability at least 0.95 each).
    for design, check in ((1.5, result.before), (theta, result.after)):
        truth = scipy.stats.norm.sf(2.0 / design)
        assert check.failure.lower <= truth <= check.failure.upper
        assert check.failure.simulations == 20_000 and check.certificate is None
    assert result.after.failure.upper < result.before.failure.lower
    # The trade: the mean cost (θ - 1.5)² rises from 0 to the repaired design's.
    assert result.before.mean_cost == 0.0
    assert result.after.mean_cost == pytest.approx((theta - 1.5) ** 2, rel=1e-6)
    assert result.stopped == "rounds"


def test_a_checkpoint_resumes_to_the_same_repair_and_refuses_another(tmp_path):
    problem = _gain_problem()
    whole = _repair(problem, rounds=2)
    path = tmp_path / "repair.npz"
    _repair(problem, rounds=1, checkpoint=path)  # interrupted after one round
    resumed = _repair(problem, rounds=2, checkpoint=path)
    np.testing.assert_array_equal(resumed.design, whole.design)
    assert resumed.rounds == whole.rounds
    first = _repair(problem, rounds=1, checkpoint=path)  # fewer rounds: the first ones
    assert first.rounds == whole.rounds[:1]
    with pytest.raises(ValueError, match=r"belongs to another repair \(weight: stored 1.0"):
        _repair(problem, rounds=2, weight=2.0, checkpoint=path)


def test_no_failure_found_stops_and_leaves_the_design():
    problem = _gain_problem()
    result = _repair(problem, rounds=3, threshold=50.0)
    assert result.stopped == "no failure found" and len(result.rounds) == 1
    assert result.rounds[0].found == 0 and result.rounds[0].iterations == 0
    np.testing.assert_array_equal(result.design, result.initial)
    assert result.after.failure.failures == result.before.failure.failures == 0


def test_the_result_round_trips_through_json_with_its_certificates():
    problem = _gain_problem()
    result = _repair(problem, rounds=1, certificate={"blocks": 20, "block_size": 50, "holdout": 5})
    assert result.before.certificate.metric == "x" and result.after.certificate.blocks == 20
    again = Repair.from_dict(json.loads(json.dumps(result.to_dict())))
    assert again.rounds == result.rounds and again.stopped == result.stopped
    assert again.after.certificate.bound == result.after.certificate.bound
    assert again.before.failure == result.before.failure


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"threshold": float("nan")}, "threshold must be a finite number"),
        ({"metric": "speed"}, "speed"),
        ({"weight": 0.0}, "weight must be positive"),
        ({"rounds": 0}, "rounds must be a positive integer"),
        ({"simulations": 0}, "simulations must be a positive integer"),
        ({"confidence": 1.0}, "confidence must be in"),
        ({"certificate": {"metric": "cost"}}, "cannot set the metric"),
        ({"certificate": "yes"}, "certificate must be True, False or a mapping"),
    ],
)
def test_bad_input_is_refused_before_any_simulation(options, message):
    problem = _gain_problem()
    arguments = {"metric": "x", "threshold": 2.0, **options}
    with pytest.raises(ValueError, match=message):
        assay.repair(problem, problem.design, key=jax.random.key(0), **arguments)


def test_a_design_outside_its_bounds_is_refused():
    problem = _gain_problem()
    with pytest.raises(ValueError, match="outside its bounds"):
        assay.repair(problem, jnp.array([5.0]), key=jax.random.key(0), metric="x", threshold=2.0)


def test_the_command_writes_the_repaired_design_and_the_summary(tmp_path, capsys):
    out = tmp_path / "repair"
    arguments = ["repair", "toy", "--threshold", "1.5", "--rounds", "1", "--samples", "64"]
    arguments += ["--chains", "8", "--steps", "60", "--simulations", "4000", "--blocks", "0"]
    assert main([*arguments, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "P(cost > 1.5)" in printed and "stopped: rounds" in printed
    summary = json.loads((out / "repair.json").read_text())
    assert summary["metric"] == "cost" and len(summary["rounds"]) == 1
    problem = assay.cases.load_problem("toy")
    design = read_design(out / "design.json", problem).design
    np.testing.assert_array_equal(np.asarray(problem.flatten(design)), summary["design"])
    assert (out / "repair.npz").exists()
