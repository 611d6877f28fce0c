"""Several starts of one optimization: placement, the best of them, one batch, resume."""

import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

import assay
from assay.optimize.starts import start_designs


def double_well(**overrides):
    """J = (θ² - 1)² + 0.3 θ (1 + 0.1 φ): wells near θ = -1 (the lower) and θ = +1.

    From θ0 = 0.9 a descent method falls into the upper well at +1; its objective is about
    0.6 above the lower one's (0.3 θ at θ = ±1), far beyond what 32 samples move it.
    """
    arguments = dict(
        exogenous={"phi": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: {"x": theta[0], "phi": phi["phi"]},
        cost=lambda t: (t["x"] ** 2 - 1.0) ** 2 + 0.3 * t["x"] * (1.0 + 0.1 * t["phi"]),
        lower=jnp.array([-2.0]),
        upper=jnp.array([2.0]),
    )
    arguments.update(overrides)
    return assay.DesignProblem(jnp.array([0.9]), **arguments)


def test_start_designs_spread_over_boxes_and_around_unbounded_entries():
    x0 = np.array([0.5, 2.0, 0.0, 1.0])
    lower = np.array([0.0, -np.inf, 0.0, -np.inf])
    upper = np.array([1.0, np.inf, np.inf, 1.5])
    designs = start_designs(x0, lower, upper, 9, seed=3)
    assert len(designs) == 9 and np.array_equal(designs[0], x0)
    rest = np.stack(designs[1:])
    # The box [0, 1]: one start in each eighth (a Latin hypercube of 8 points).
    assert sorted(np.floor(rest[:, 0] * 8).astype(int).tolist()) == list(range(8))
    assert np.all(rest[:, 2] >= 0.0) and np.all(rest[:, 3] <= 1.5)  # reflected into bounds
    assert len(set(rest[:, 1].round(12))) == 8  # unbounded: distinct perturbations
    again = start_designs(x0, lower, upper, 9, seed=3)
    assert all(np.array_equal(a, b) for a, b in zip(designs, again, strict=True))


def test_starts_find_the_lower_well_a_single_start_misses(key):
    problem = double_well()
    single = assay.optimize(problem, key=key, samples=32)
    assert float(single.design[0]) == pytest.approx(1.0, abs=0.1)  # the upper well
    several = assay.optimize(problem, key=key, samples=32, starts=4)
    assert float(several.design[0]) == pytest.approx(-1.0, abs=0.1)
    assert len(several.starts) == 4
    assert several.objective == min(start.objective for start in several.starts)
    assert several.objective < single.objective - 0.5
    # Start 0 is the single run, from the given design, evaluated in the batch.
    assert float(several.starts[0].design[0]) == pytest.approx(float(single.design[0]), abs=1e-9)
    assert several.initial_objective == pytest.approx(single.initial_objective, rel=1e-12)
    assert several.settings["starts"] == 4 and "starts" not in single.settings
    assert single.starts == ()
    placed = [start.settings["initial_design"][0] for start in several.starts]
    assert placed[0] == 0.9 and len(set(placed)) == 4


def test_the_callback_hears_every_start(key):
    heard = []
    assay.optimize(
        double_well(), key=key, samples=16, starts=3, callback=lambda r: heard.append(r.start)
    )
    assert set(heard) == {0, 1, 2}


def test_resuming_several_starts_reaches_the_uninterrupted_result(key, tmp_path):
    problem = double_well()
    uninterrupted = assay.optimize(problem, key=key, samples=16, starts=3)

    def interrupt(record):
        if record.start == 1 and record.iteration == 2:
            raise KeyboardInterrupt

    checkpoint = tmp_path / "run.npz"
    stopped = assay.optimize(
        problem, key=key, samples=16, starts=3, checkpoint=checkpoint, callback=interrupt
    )
    assert stopped.status == "interrupted"
    assert sorted(path.name for path in tmp_path.iterdir()) == [
        "run.start-0.npz",
        "run.start-1.npz",
        "run.start-2.npz",
    ]
    resumed = assay.optimize(problem, key=key, samples=16, starts=3, checkpoint=checkpoint)
    assert resumed.status == uninterrupted.status
    for a, b in zip(resumed.starts, uninterrupted.starts, strict=True):
        np.testing.assert_array_equal(a.design, b.design)
        assert a.objective == b.objective


def test_bad_starts_are_refused(key):
    for starts in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match="starts must be a positive integer"):
            assay.optimize(double_well(), key=key, samples=8, starts=starts)
    with pytest.raises(ValueError, match="fixed sample set"):
        assay.optimize(
            double_well(), key=key, samples=8, starts=2, method=assay.Adam(resample=True)
        )
