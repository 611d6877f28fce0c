"""CMA-ES then L-BFGS-B (`method="cma-es+L-BFGS-B"`): the global minimum of a double well,
deterministic runs, checkpoint resumes, one history record per generation, its options."""

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

import assay
from assay.cli import main
from assay.optimize import METHODS, Status
from assay.optimize.choice import choose_method

SAMPLES = 16


def double_well(design=(0.9, 0.8)):
    """J = (x² - 1)² + 0.3 x + (y - 0.5)² at (x, y) = θ (1 + φ/20), with x in [-2, 2] and y
    unbounded. The tilt makes the well near x = -1 the global one (J about -0.3) and the one
    near x = +1 a local one (J about +0.3), which L-BFGS-B reaches from x = 0.9."""
    return assay.DesignProblem(
        jnp.asarray(design),
        exogenous={"phi": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: theta * (1.0 + phi["phi"] / 20.0),
        cost=lambda t: (t[0] ** 2 - 1.0) ** 2 + 0.3 * t[0] + (t[1] - 0.5) ** 2,
        lower=jnp.array([-2.0, -jnp.inf]),
        upper=jnp.array([2.0, jnp.inf]),
    )


def optimize(key, method, **options):
    return assay.optimize(double_well(), key=key, samples=SAMPLES, method=method, **options)


def same_run(first, second):
    assert np.array_equal(first.design, second.design)
    assert [dataclasses.replace(r, elapsed=0.0) for r in first.history] == [
        dataclasses.replace(r, elapsed=0.0) for r in second.history
    ]
    assert (first.status, first.message, first.evaluations) == (
        second.status,
        second.message,
        second.evaluations,
    )
    assert first.settings == second.settings


@pytest.mark.parametrize("seed", range(4))
def test_the_search_finds_the_global_well_that_lbfgsb_misses(key, seed):
    tolerance = 1e-10
    local = optimize(key, assay.LBFGSB(tolerance=tolerance))
    assert local.status is Status.CONVERGED and float(local.design[0]) > 0.5
    # From x = 0.9 the global well is 1.9 away, 0.95 typical sizes (the box's half width, 2):
    # a search of sigma = 0.7 finds it for 38 of the seeds 0 to 39 (0.5, the default, for 24).
    method = assay.CMAES(sigma=0.7, generations=20, seed=seed, tolerance=tolerance)
    result = optimize(key, method)
    assert result.status is Status.CONVERGED and result.success, result.message
    assert result.message.startswith("CMA-ES: 20 generations of 6 (the generation limit), best ")
    assert "; L-BFGS-B: CONVERGENCE" in result.message
    # The reference: L-BFGS-B started inside the global well, on the same sample set. Both
    # stop where a relative decrease of the objective falls below `tolerance`; near a minimum
    # with J'' ≈ 8 in x (2 in y), that leaves each within sqrt(2 tolerance / 2) = 1e-5.
    reference = assay.optimize(
        double_well((-0.9, 0.8)),
        key=key,
        samples=SAMPLES,
        method=assay.LBFGSB(tolerance=tolerance),
    )
    assert reference.status is Status.CONVERGED and float(reference.design[0]) < -0.5
    np.testing.assert_allclose(result.design, reference.design, rtol=0, atol=2e-5)
    assert result.objective == pytest.approx(reference.objective, rel=0, abs=1e-9)
    assert result.objective < local.objective - 0.5


def test_history_is_one_record_per_generation_then_the_polish(key, tmp_path):
    generations, population = 7, 6
    checkpoint = tmp_path / "run.npz"
    method = assay.CMAES(generations=generations)
    result = optimize(key, method, checkpoint=checkpoint)
    searched, polish = result.history[:generations], result.history[generations:]
    # Generation g has evaluated the initial design and g populations, and records the best
    # design so far: its objective never rises.
    assert [r.evaluations for r in searched] == [
        1 + g * population for g in range(1, generations + 1)
    ]
    objectives = [r.objective for r in searched]
    assert objectives == sorted(objectives, reverse=True)
    assert [r.iteration for r in result.history] == list(range(1, result.iterations + 1))
    # The polish is L-BFGS-B from the best design of the search: the same run, bit for bit,
    # as L-BFGS-B from that design.
    with np.load(checkpoint) as saved:
        designs, objectives_logged = saved["designs"], saved["scalars"][:, 0]
    searched_evaluations = searched[-1].evaluations
    best = designs[np.argmin(objectives_logged[:searched_evaluations])]
    assert objectives_logged[:searched_evaluations].min() == searched[-1].objective
    from_best = assay.optimize(
        double_well(tuple(best)), key=key, samples=SAMPLES, method=assay.LBFGSB()
    )
    assert len(polish) == from_best.iterations >= 1
    assert [r.objective for r in polish] == [r.objective for r in from_best.history]
    assert np.array_equal(result.design, from_best.design)
    assert result.status is from_best.status is Status.CONVERGED
    assert result.message.endswith(f"; L-BFGS-B: {from_best.message}")


def test_runs_are_deterministic_and_the_seed_chooses_the_draws(key):
    method = assay.CMAES(generations=10, seed=3)
    same_run(optimize(key, method), optimize(key, method))
    other = optimize(key, dataclasses.replace(method, seed=4))
    assert other.history[0].objective != optimize(key, method).history[0].objective


@pytest.mark.parametrize("stop_at", [3, 12])  # in the search; in the polish
def test_a_checkpoint_resumes_to_the_uninterrupted_bits(key, tmp_path, stop_at):
    method = assay.CMAES(generations=10)
    uninterrupted = optimize(key, method)
    assert uninterrupted.iterations > 12
    checkpoint = tmp_path / "run.npz"
    stopped = optimize(
        key, method, checkpoint=checkpoint, callback=lambda record: record.iteration == stop_at
    )
    assert stopped.status is Status.STOPPED and stopped.iterations == stop_at
    if stop_at <= 10:
        assert stopped.message.endswith("; stopped by callback")
    resumed = optimize(key, method, checkpoint=checkpoint)
    same_run(resumed, uninterrupted)
    with pytest.raises(ValueError, match=r"another run \(different seed"):
        optimize(key, dataclasses.replace(method, seed=1), checkpoint=checkpoint)


def test_generations_that_use_every_iteration_leave_no_polish(key):
    result = optimize(key, assay.CMAES(generations=10), max_iterations=4)
    assert result.status is Status.MAX_ITERATIONS and result.iterations == 4
    assert result.message == (
        f"CMA-ES: 4 generations of 6 (the generation limit), best {result.objective:.6g}; "
        "no iterations left for L-BFGS-B (max_iterations=4)"
    )
    assert result.evaluations == 1 + 4 * 6


def test_the_search_ends_when_its_stopping_test_passes(key):
    result = optimize(key, assay.CMAES(generations=2000, population=4), max_iterations=3000)
    assert result.status is Status.CONVERGED, result.message
    assert "(its stopping test passed)" in result.message
    # The search has collapsed onto a minimum: the polish may converge without a step.
    generations = int(result.message.split()[1])
    assert generations < 2000 and result.iterations >= generations
    assert "; L-BFGS-B: CONVERGENCE" in result.message


def test_the_name_and_the_shorthands_run_the_method_value(key):
    assert METHODS[-1] == "cma-es+L-BFGS-B" and choose_method("cma-es+L-BFGS-B") == assay.CMAES()
    by_name = optimize(key, "cma-es+L-BFGS-B", tolerance=1e-9, scale=None, max_iterations=60)
    by_value = optimize(key, assay.CMAES(tolerance=1e-9, scale=None), max_iterations=60)
    same_run(by_name, by_value)
    assert by_value.method == "cma-es+L-BFGS-B"
    settings = by_value.settings
    assert (settings["tolerance"], settings["scale"], settings["learning_rate"]) == (
        1e-9,
        None,
        None,
    )
    assert list(settings)[-4:] == ["population", "sigma", "generations", "seed"]
    assert [settings[name] for name in ("population", "sigma", "generations", "seed")] == [
        None,
        0.5,
        50,
        0,
    ]
    with pytest.raises(ValueError, match="learning_rate is an option of Adam, not of 'cma-es"):
        optimize(key, "cma-es+L-BFGS-B", learning_rate=0.1)


def test_the_command_line_runs_it(capsys, tmp_path):
    argv = ["--quiet", "optimize", "toy", "--method", "cma-es+L-BFGS-B", "--samples", "32"]
    assert main([*argv, "--max-iterations", "60", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "optimize.json").read_text())
    assert summary["optimized"]["objective"] < summary["initial"]["objective"]
    assert "cma-es+L-BFGS-B" in json.dumps(summary)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"population": 3}, r"population must be None .* or an integer >= 4 .*, got 3"),
        ({"population": 6.0}, "population must be"),
        ({"population": True}, "population must be"),
        ({"sigma": 0.0}, r"sigma must be a finite number > 0 .*, got 0\.0"),
        ({"sigma": float("inf")}, "sigma must be"),
        ({"sigma": "wide"}, "sigma must be"),
        ({"generations": 0}, "generations must be an integer >= 1, got 0"),
        ({"generations": 2.5}, "generations must be"),
        ({"seed": -1}, r"seed must be an integer in \[0, 2\*\*32\), got -1"),
        ({"seed": 2**32}, "seed must be"),
        ({"seed": 1.0}, "seed must be"),
        ({"tolerance": -1.0}, r"tolerance must be None .* > 0, got -1\.0"),
        ({"scale": "unit"}, r"scale must be \"auto\" .* or None .*'unit'"),
    ],
)
def test_bad_options_are_refused_when_the_method_is_made(options, message):
    with pytest.raises(ValueError, match=message):
        assay.CMAES(**options)
