"""`assay.challenge` and `assay certify --challenge`: a search against a certificate's end
point, which refutes it when it finds a run above it."""

import json

import jax
import jax.numpy as jnp
import numpyro.distributions as dist
import pytest

import assay
from assay.certify.result import Certificate
from assay.cli import main


def _spiked_problem() -> assay.DesignProblem:
    """A metric u + 5 sigmoid(20 (a - 3.5)), u ~ U(0, 1), a ~ N(0, 1): bounded by 1 except on
    a rare spike (P(a > 3.5) = 2.3e-4) that 1,000 runs most likely miss, so a fit of them puts
    the end point near 1, and a search that climbs a finds runs near 6."""
    return assay.DesignProblem(
        jnp.array([1.0]),
        exogenous={"u": dist.Uniform(0.0, 1.0), "a": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: (
            theta[0] * phi["u"] + 5.0 * jax.nn.sigmoid(20.0 * (phi["a"] - 3.5))
        ),
        cost=lambda x: x,
    )


SMALL = dict(blocks=50, block_size=20, holdout=10)


@pytest.fixture(scope="module")
def spiked():
    problem = _spiked_problem()
    # This key's 1,000 fitted runs miss the spike (key 0's do not): the fit puts the end point
    # at 1.002, and the tail is credibly bounded.
    certificate = assay.certify(problem, problem.design, key=jax.random.key(1), **SMALL)
    return problem, certificate


def test_a_run_above_the_end_point_refutes_it(spiked):
    problem, certificate = spiked
    assert certificate.credibly_bounded and certificate.endpoint_bound < 2.0
    checked = assay.challenge(problem, problem.design, certificate, key=jax.random.key(2))
    found = checked.challenge
    assert found.refuted and found.found > 0 and found.worst > certificate.endpoint_bound
    assert float(found.worst_draw["a"]) > 3.0  # the spike, where the search must climb
    value = problem.simulate(
        problem.design, {k: jnp.asarray(v) for k, v in found.worst_draw.items()}
    )
    assert float(value) == pytest.approx(found.worst, rel=1e-9)  # the run can be replayed
    assert "the end point is refuted" in checked.statement
    assert "REFUTED" in checked.summary_table()
    again = Certificate.from_dict(json.loads(json.dumps(checked.to_dict())))
    assert again.challenge == found or again.challenge.to_dict() == found.to_dict()
    assert checked.bound == certificate.bound  # the bound itself is untouched


def test_what_cannot_be_challenged_is_refused(spiked):
    problem, certificate = spiked
    normal = assay.DesignProblem(
        jnp.array([1.0]),
        exogenous={"a": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: theta[0] * phi["a"],
        cost=lambda x: x,
    )
    unbounded = assay.certify(normal, normal.design, key=jax.random.key(0), **SMALL)
    assert not unbounded.credibly_bounded
    with pytest.raises(ValueError, match="states no end point"):
        assay.challenge(normal, normal.design, unbounded, key=jax.random.key(1))
    with pytest.raises(ValueError, match="not the certified one"):
        assay.challenge(problem, jnp.array([0.5]), certificate, key=jax.random.key(1))


def _cubic_problem() -> assay.DesignProblem:
    """J = a^3 + u, a ~ U(-1, 1): the slope of a pair over a is a1^2 + a1 a2 + a2^2, at most
    3, which only pairs near a corner (both near 1 or both near -1) come close to."""
    return assay.DesignProblem(
        jnp.array([1.0]),
        exogenous={"a": dist.Uniform(-1.0, 1.0), "u": dist.Uniform(0.0, 1.0)},
        simulate=lambda theta, phi: theta[0] * phi["a"] ** 3 + phi["u"],
        cost=lambda x: x,
    )


@pytest.mark.parametrize(
    ("seed", "refuted"),
    # Seed 1's 1,000 pairs put the slopes' end point at 2.93, below the true 3; seed 0's at
    # 5.19, above it.
    [(1, True), (0, False)],
)
def test_a_sensitivity_end_point_is_challenged_by_a_search_over_pairs(seed, refuted):
    problem = _cubic_problem()
    study = dict(vary=["a"], nominal={"u": 0.5})
    slopes = assay.sensitivity(problem, problem.design, key=jax.random.key(seed), **study, **SMALL)
    assert slopes.credibly_bounded
    assert (slopes.endpoint_bound < 3.0) == refuted
    checked = assay.challenge(
        problem, problem.design, slopes, key=jax.random.key(2), nominal=study["nominal"]
    )
    found = checked.challenge
    assert found.refuted == refuted and found.threshold == slopes.endpoint_bound
    assert checked.bound == slopes.bound
    if not refuted:
        assert found.found == 0 and "refuted" not in checked.statement
        return
    first, second = float(found.worst_draw["a/1"]), float(found.worst_draw["a/2"])
    assert float(found.worst_draw["u"]) == 0.5  # the nominal name stays at its value
    # The slope of the pair, by hand: (a1^3 - a2^3) / |a1 - a2|, within the true supremum 3.
    assert found.worst == pytest.approx(first**2 + first * second + second**2, rel=1e-9)
    assert slopes.endpoint_bound < found.worst <= 3.0
    assert "a search over pairs found a slope of" in checked.statement
    assert f"pairs above {slopes.endpoint_bound:.3g}" in checked.summary_table()


def test_a_search_over_pairs_needs_the_names_a_sensitivity_study_had():
    problem = _cubic_problem()
    slopes = assay.sensitivity(
        problem, problem.design, key=jax.random.key(1), vary=["a"], nominal={"u": 0.5}, **SMALL
    )
    with pytest.raises(ValueError, match=r"nominal values are needed .* missing \['u'\]"):
        assay.challenge(problem, problem.design, slopes, key=jax.random.key(2))


def test_the_command_challenges_and_saves_the_outcome(tmp_path, capsys):
    out = tmp_path / "certificate"
    arguments = ["certify", "toy", "--blocks", "30", "--block-size", "20", "--holdout", "5"]
    assert main([*arguments, "--challenge", "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    record = json.loads((out / "certificate-worst-case.json").read_text())
    # The toy's cost has a normal term: its tail is not credibly bounded, and there is no end
    # point to search above.
    assert record["prob_bounded"] < record["confidence"] and record["challenge"] is None
    assert "--challenge: the certificate states no end point; nothing to challenge" in printed


ONE_NAME_CASES = """
import jax.numpy as jnp
import numpyro.distributions as dist

import assay


def bounded():
    return assay.DesignProblem(
        jnp.array([1.0]),
        exogenous={"u": dist.Uniform(0.0, 1.0)},
        simulate=lambda theta, phi: theta[0] * phi["u"],
        cost=lambda x: x,
    )


def cubic():
    return assay.DesignProblem(
        jnp.array([1.0]),
        exogenous={"a": dist.Uniform(-1.0, 1.0)},
        simulate=lambda theta, phi: theta[0] * phi["a"] ** 3,
        cost=lambda x: x,
    )
"""


@pytest.mark.parametrize(("command", "factory"), [("certify", "bounded"), ("sensitivity", "cubic")])
def test_the_commands_challenge_a_stated_end_point(tmp_path, capsys, command, factory):
    path = tmp_path / "cases.py"
    path.write_text(ONE_NAME_CASES)
    out = tmp_path / "certificate"
    sizes = ["--blocks", "50", "--block-size", "20", "--holdout", "10"]
    arguments = [command, f"{path}:{factory}", *sizes, "--challenge", "--quiet"]
    assert main([*arguments, "--out", str(out)]) == 0
    kind = "worst-case" if command == "certify" else "sensitivity"
    record = json.loads((out / f"certificate-{kind}.json").read_text())
    assert record["prob_bounded"] >= record["confidence"]
    found = record["challenge"]
    assert found["threshold"] == record["endpoint_bound"] and found["simulations"] > 0
    if command == "certify":  # u's end point, 1, is below the stated one: no run above it
        assert record["endpoint_bound"] >= 1.0 and not found["refuted"]
    printed = capsys.readouterr().out
    assert "end point challenged" in printed
