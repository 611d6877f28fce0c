"""The worst runs of a certificate: found again from the block keys, checked to the bit."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

from assay.certify.planning import plan
from assay.certify.sampling import block_maxima, slope_maxima
from assay.certify.worst import WorstRuns, worst_runs
from assay.problem import DesignProblem

DESIGN = jnp.array([1.0])
KEY = jax.random.key(7)


def problem(scale=1.0, fail_above=None):
    def simulate(theta, phi):
        value = scale * theta[0] * phi["a"] ** 2 + phi["b"] + jnp.sum(phi["c"])
        if fail_above is not None:
            value = jnp.where(phi["a"] > fail_above, jnp.nan, value)
        return value

    return DesignProblem(
        DESIGN,
        exogenous={
            "a": dist.Normal(0.0, 1.0),
            "b": dist.Uniform(0.0, 1.0),
            "c": dist.Normal(0.0, 0.1).expand([3]).to_event(1),
        },
        simulate=simulate,
        cost=lambda trace: trace,
    )


def block_values(p, block, size, **kwargs):
    """Block `block`'s draws and metrics, computed here the plain way (not bit-exact)."""
    phis = p.sample_exogenous(jax.random.fold_in(KEY, block), size)
    return phis, np.asarray(p.evaluate(DESIGN, phis, **kwargs))


@pytest.mark.parametrize("block_size", [40, 300])  # 300: blocks run in groups of 4
def test_worst_runs_are_the_runs_of_the_largest_maxima(block_size):
    p = problem()
    assert plan(p, DESIGN, block_size, 10, 1, None, 1)[1].group == (1 if block_size < 256 else 4)
    sample = block_maxima(p, DESIGN, key=KEY, blocks=10, block_size=block_size, start=3)
    worst = worst_runs(p, DESIGN, KEY, sample, count=5)
    order = np.argsort(-sample.maxima)[:5]
    assert worst.count == 5 and worst.kind == "worst-case" and worst.pair_values is None
    np.testing.assert_array_equal(worst.blocks, 3 + order)
    np.testing.assert_array_equal(worst.values, sample.maxima[order])  # to the bit
    assert worst.exogenous["c"].shape == (5, 3) and worst.exogenous["a"].shape == (5,)
    for i, block in enumerate(worst.blocks):
        phis, metrics = block_values(p, int(block), block_size)
        run = int(worst.runs[i])
        assert run == int(np.argmax(metrics))
        np.testing.assert_allclose(metrics[run], worst.values[i], rtol=1e-12)
        for name, draws in worst.draws(i).items():
            np.testing.assert_array_equal(draws, np.asarray(phis[name][run]))


def test_single_precision_maxima_are_reproduced():
    p = problem()
    sample = block_maxima(p, DESIGN, key=KEY, blocks=10, block_size=40, precision="single")
    worst = worst_runs(p, DESIGN, KEY, sample, count=3)
    np.testing.assert_array_equal(worst.values, np.sort(sample.maxima)[::-1][:3])
    assert worst.precision == "single"
    assert worst.exogenous["a"].dtype == np.float64  # the draws as made, before the cast


def test_sensitivity_worst_pairs_give_their_slopes():
    p = problem()
    nominal = {"b": 0.5, "c": jnp.zeros(3)}
    sample = slope_maxima(p, DESIGN, key=KEY, vary=["a"], nominal=nominal, blocks=10, block_size=30)
    worst = worst_runs(p, DESIGN, KEY, sample, count=4, nominal=nominal)
    assert worst.kind == "sensitivity" and worst.vary == ("a",)
    np.testing.assert_array_equal(worst.values, np.sort(sample.maxima)[::-1][:4])
    a = worst.exogenous["a"]
    assert a.shape == (4, 2) and worst.exogenous["c"].shape == (4, 2, 3)
    np.testing.assert_array_equal(worst.exogenous["b"], 0.5)  # frozen at the nominal value
    # J = a^2 + 0.5: the pair's metrics and its slope follow from its two draws
    np.testing.assert_allclose(worst.pair_values, a**2 + 0.5, rtol=1e-12)
    np.testing.assert_allclose(
        np.abs(a[:, 0] ** 2 - a[:, 1] ** 2) / np.abs(a[:, 0] - a[:, 1]), worst.values, rtol=1e-10
    )
    for i, block in enumerate(worst.blocks):
        phis = p.freeze(**nominal).sample_exogenous(jax.random.fold_in(KEY, int(block)), 60)
        run = int(worst.runs[i])
        np.testing.assert_array_equal(a[i], [phis["a"][run], phis["a"][30 + run]])
    with pytest.raises(ValueError, match="nominal values are needed"):
        worst_runs(p, DESIGN, KEY, sample)


def test_a_failed_run_is_found_as_the_worst():
    p = problem(fail_above=2.2)
    sample = block_maxima(p, DESIGN, key=KEY, blocks=10, block_size=40, nonfinite="inf")
    failed = sample.failed_blocks
    assert 0 < len(failed) < 10  # P(a > 2.2) = 1.4%: about 4 of 10 blocks of 40
    worst = worst_runs(p, DESIGN, KEY, sample, count=len(failed) + 1)
    assert set(worst.blocks[: len(failed)].tolist()) == set(failed)
    assert np.all(np.isinf(worst.values[: len(failed)])) and np.isfinite(worst.values[-1])
    assert np.all(worst.exogenous["a"][: len(failed)] > 2.2)


def test_round_trip_and_count_larger_than_blocks():
    p = problem()
    sample = block_maxima(p, DESIGN, key=KEY, blocks=10, block_size=20)
    worst = worst_runs(p, DESIGN, KEY, sample, count=50)
    assert worst.count == 10
    np.testing.assert_array_equal(np.sort(worst.blocks), np.arange(10))
    back = WorstRuns.from_dict(json.loads(json.dumps(worst.to_dict())))
    for field in ("blocks", "runs", "values"):
        np.testing.assert_array_equal(getattr(back, field), getattr(worst, field))
    for name in worst.exogenous:
        np.testing.assert_array_equal(back.exogenous[name], worst.exogenous[name])
    assert (back.kind, back.metric, back.design_hash, back.key_data) == (
        worst.kind,
        worst.metric,
        worst.design_hash,
        worst.key_data,
    )
    with pytest.raises(ValueError, match="index must be in"):
        worst.draws(10)
    with pytest.raises(ValueError, match="not assay's worst runs"):
        WorstRuns.from_dict({"format": "something else"})


def test_maxima_of_another_design_key_or_problem_are_refused():
    p = problem()
    sample = block_maxima(p, DESIGN, key=KEY, blocks=10, block_size=20)
    with pytest.raises(ValueError, match="sampled for another design"):
        worst_runs(p, DESIGN + 1.0, KEY, sample)
    with pytest.raises(ValueError, match="sampled with another key"):
        worst_runs(p, DESIGN, jax.random.key(8), sample)
    # the same design and names, another simulator: the maxima are not reproduced
    with pytest.raises(ValueError, match="did not reproduce the stored maxima"):
        worst_runs(problem(scale=1.5), DESIGN, KEY, sample)
    with pytest.raises(ValueError, match="count must be an integer >= 1"):
        worst_runs(p, DESIGN, KEY, sample, count=0)
    with pytest.raises(ValueError, match="maxima must be a BlockMaxima"):
        worst_runs(p, DESIGN, KEY, sample.maxima)
    with pytest.raises(ValueError, match="nominal applies to sensitivity"):
        worst_runs(p, DESIGN, KEY, sample, nominal={"b": 0.5})
