"""`assay.failure_probability` against probabilities known in closed form.

Two standard normals a, b and the metric a + b + offset (the design's one entry): P(metric > t)
= 1 - Φ((t - offset) / sqrt(2)). With a uniform u in place of b (a bounded name, which subset
simulation moves through its quantile function), P(a + u > t) = G(t) - G(t - 1), where
G(s) = s Φ̄(s) - φ(s) is an antiderivative of Φ̄ = 1 - Φ.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
import scipy.stats

import assay
from assay.cases import toy
from assay.certify.rules import clopper_pearson
from assay.failure.monte_carlo import BLOCK
from assay.failure.standard_normal import standard_normal_space

OFFSET = 0.5


def _sum_problem(second: dist.Distribution) -> assay.DesignProblem:
    return assay.DesignProblem(
        jnp.array([OFFSET]),
        exogenous={"a": dist.Normal(0.0, 1.0), "b": second},
        simulate=lambda theta, phi: phi["a"] + phi["b"] + theta[0],
        cost=lambda trace: trace,
        upper=jnp.array([1.0]),
    )


@pytest.fixture(scope="module")
def normals():
    return _sum_problem(dist.Normal(0.0, 1.0))


def _threshold(probability: float) -> float:
    """The threshold that a + b + OFFSET exceeds with `probability`."""
    return OFFSET + math.sqrt(2.0) * float(scipy.stats.norm.isf(probability))


def _bounded_exact(excess: float) -> float:
    """P(a + u > excess) for a standard normal a and u uniform on (0, 1)."""

    def antiderivative(s: float) -> float:
        return s * scipy.stats.norm.sf(s) - scipy.stats.norm.pdf(s)

    return float(antiderivative(excess) - antiderivative(excess - 1.0))


def test_mc_interval_contains_the_exact_probability(normals):
    result = assay.failure_probability(
        normals,
        normals.design,
        key=jax.random.key(0),
        metric="cost",
        threshold=_threshold(0.01),
        simulations=20_000,
        confidence=0.999,
    )
    # The interval is exact: at 99.9% it misses the truth for one key in a thousand, so the
    # test does not depend on having picked a lucky key.
    assert result.lower < 0.01 < result.upper
    assert result.exact and result.method == "mc" and result.simulations == 20_000
    assert result.estimate == result.failures / 20_000
    assert result.effective_sample_size == 20_000


def test_mc_counts_the_failures_of_its_documented_draws(normals):
    # 2,500 runs: two whole blocks and half of a third, drawn from fold_in(key, block).
    key, threshold = jax.random.key(3), _threshold(0.02)
    result = assay.failure_probability(
        normals, normals.design, key=key, metric="cost", threshold=threshold, simulations=2_500
    )
    blocks = [normals.sample_exogenous(jax.random.fold_in(key, b), BLOCK) for b in range(3)]
    draws = jax.tree_util.tree_map(lambda *parts: jnp.concatenate(parts)[:2_500], *blocks)
    values = np.asarray(normals.evaluate(normals.design, draws))
    assert result.failures == int(np.sum(values > threshold))
    low, high = clopper_pearson(result.failures, 2_500, 0.95)
    assert (result.lower, result.upper) == (low, high)


def test_mc_does_not_depend_on_the_chunk_size(normals):
    results = [
        assay.failure_probability(
            normals,
            normals.design,
            key=jax.random.key(1),
            metric="cost",
            threshold=_threshold(0.05),
            simulations=3_500,
            chunk_size=chunk,
        )
        for chunk in (1_000, 2_000, 10_000)
    ]
    assert results[0] == results[1] == results[2]


def test_subset_simulation_finds_a_rare_probability_with_few_simulations(normals):
    truth = 1e-5
    result = assay.failure_probability(
        normals,
        normals.design,
        key=jax.random.key(0),
        metric="cost",
        threshold=_threshold(truth),
        method="subset",
        simulations=4_000,
    )
    # Over 30 keys, log(estimate) had a standard deviation of 0.18 at 4,000 samples per level
    # (0.37 with the random-walk chains before); three of them are a factor exp(0.54) = 1.7.
    assert truth / 1.7 < result.estimate < 1.7 * truth
    assert not result.exact and result.reached and result.failures is None
    assert result.lower < result.estimate < result.upper
    # Four or five levels of 4,000 samples, each after the first from 400 chains of 10 states
    # (3,600 new runs): at most 22,000 runs, where crude Monte Carlo would need
    # (1 - p) / (p 0.18^2) = 3,100,000 for the same spread.
    assert len(result.levels) in (4, 5)
    assert result.simulations == 4_000 + 3_600 * len(result.levels) <= 22_000
    assert math.isclose(math.prod(result.conditional), result.estimate)
    assert list(result.levels) == sorted(result.levels)
    # The proposal's step adapts toward an acceptance of 0.44; over 30 keys every level's
    # was in [0.38, 0.53].
    assert all(0.3 < rate < 0.6 for rate in result.acceptance)


def _ten_normals() -> assay.DesignProblem:
    """The sum of ten standard normals (one batched name) over sqrt(10), plus OFFSET: a
    standard normal, so P(metric > t) is as for two."""
    return assay.DesignProblem(
        jnp.array([OFFSET]),
        exogenous={"x": dist.Normal(jnp.zeros(10), 1.0)},
        simulate=lambda theta, phi: jnp.sum(phi["x"]) / math.sqrt(10.0) + theta[0],
        cost=lambda trace: trace,
        upper=jnp.array([1.0]),
    )


@pytest.mark.parametrize("dimensions", [2, 10])
def test_subset_intervals_hold_at_their_confidence(normals, dimensions):
    # 200 keys at p = 1e-5, 1,000 samples per level. Over keys 0-399 the 95% interval held in
    # 100% in two dimensions and ten (benchmarks/subset_coverage.py; 97.8% and 91.2% with the
    # random-walk chains before, which fail in ten); if it holds in at least 95%, 180 or fewer
    # of 200 has probability below 0.002. Au and Beck's uncorrelated-levels interval held in
    # 186 of these 200 in either dimension (70%, 28 of 40, with the random-walk chains).
    truth = 1e-5
    problem = normals if dimensions == 2 else _ten_normals()
    threshold = _threshold(truth) if dimensions == 2 else OFFSET + scipy.stats.norm.isf(truth)
    held = sum(
        result.lower <= truth <= result.upper
        for result in (
            assay.failure_probability(
                problem,
                problem.design,
                key=jax.random.key(seed),
                metric="cost",
                threshold=float(threshold),
                method="subset",
                simulations=1_000,
            )
            for seed in range(200)
        )
    )
    assert held > 180


def test_subset_simulation_moves_a_bounded_name_through_its_quantile_function():
    problem = _sum_problem(dist.Uniform(0.0, 1.0))
    truth = _bounded_exact(4.0)  # 3.8e-4
    result = assay.failure_probability(
        problem,
        problem.design,
        key=jax.random.key(0),
        metric="cost",
        threshold=4.0 + OFFSET,
        method="subset",
        simulations=2_000,
    )
    # Over 30 keys, log(estimate / truth) had mean -0.04 and standard deviation 0.18 at 2,000
    # samples per level (0.35 with the random-walk chains before); three of them are a factor
    # exp(0.55) = 1.7.
    assert truth / 1.7 < result.estimate < 1.7 * truth
    assert len(result.levels) == 3 and result.reached


def test_standard_normal_coordinates_invert_each_law_numpyro_can():
    covariance = jnp.array([[4.0, 1.0], [1.0, 2.0]])
    laws = {
        "n": (dist.Normal(1.0, 2.0), scipy.stats.norm(1.0, 2.0)),
        "ln": (dist.LogNormal(0.5, 0.3), scipy.stats.lognorm(0.3, scale=math.exp(0.5))),
        "e": (dist.Exponential(2.0), scipy.stats.expon(scale=0.5)),
        "u": (dist.Uniform(1.0, 3.0).expand([2]).to_event(1), scipy.stats.uniform(1.0, 2.0)),
    }
    exogenous = {name: law for name, (law, _) in laws.items()}
    exogenous["m"] = dist.MultivariateNormal(jnp.zeros(2), covariance)
    exogenous["beta"] = dist.Beta(2.0, 3.0)  # its icdf needs TensorFlow Probability
    problem = assay.DesignProblem(
        jnp.array([0.0]),
        exogenous=exogenous,
        simulate=lambda theta, phi: phi["n"] + theta[0],
        cost=lambda trace: trace,
    )
    space = standard_normal_space(problem, "subset")
    assert space.exact == ("e", "ln", "m", "n", "u") and space.unconstrained == ("beta",)
    u = jnp.linspace(-2.0, 2.5, space.size)
    pieces = np.split(np.asarray(u), [1, 2, 3, 5, 6])  # the names' coordinates, sorted
    parts = dict(zip(["beta", "e", "ln", "m", "n", "u"], pieces, strict=True))
    phi = space.exogenous(u)
    for name, (_, reference) in laws.items():
        expected = reference.ppf(scipy.stats.norm.cdf(parts[name]))
        np.testing.assert_allclose(np.asarray(phi[name]).reshape(-1), expected, rtol=1e-12)
    np.testing.assert_allclose(phi["m"], np.linalg.cholesky(covariance) @ parts["m"], rtol=1e-12)
    np.testing.assert_allclose(space.vector(phi), u, atol=1e-12)
    # Only the Beta's logit coordinate is weighed: its density there over the standard normal.
    z = float(parts["beta"][0])
    b = 1.0 / (1.0 + math.exp(-z))
    weight = scipy.stats.beta(2.0, 3.0).logpdf(b) + math.log(b * (1.0 - b))
    assert math.isclose(space.log_weight(u), weight - scipy.stats.norm.logpdf(z), rel_tol=1e-12)


def test_subset_simulation_refuses_what_it_cannot_move(normals):
    counted = _sum_problem(dist.Poisson(2.0))
    with pytest.raises(ValueError, match=r"'b' has a discrete support.*freeze it.*method='mc'"):
        assay.failure_probability(
            counted,
            counted.design,
            key=jax.random.key(0),
            metric="cost",
            threshold=9.0,
            method="subset",
        )
    joint = assay.DesignProblem(
        normals.design,
        exogenous=normals.exogenous,
        simulate=normals.simulate,
        cost=normals.cost,
        sampler=lambda key, n: normals.sample_exogenous(key, n),
    )
    with pytest.raises(ValueError, match="draws its names jointly with a sampler"):
        assay.failure_probability(
            joint,
            joint.design,
            key=jax.random.key(0),
            metric="cost",
            threshold=9.0,
            method="subset",
        )


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"threshold": math.inf}, r"threshold must be a finite number .* got inf"),
        ({"threshold": math.nan}, r"threshold must be a finite number .* got nan"),
        ({"metric": "peak"}, r"unknown metric 'peak'; this problem has \['cost'\]"),
        ({"simulations": 0}, "simulations must be a positive integer, got 0"),
        ({"confidence": 1.0}, r"confidence must be in \(0, 1\), e.g. 0.95; got 1.0"),
        ({"method": "ce"}, r"unknown method 'ce'; choose one of \['mc', 'is', 'subset'\]"),
        ({"key": None}, "key is required"),
        ({"p0": 0.2}, r"p0 is an option of method='is' and method='subset', not of method='mc'"),
        (
            {"chunk_size": 1_500},
            r"chunk_size must be a multiple of 1000 \(.*\), got 1500; pass 1000",
        ),
        ({"design": jnp.array([2.0])}, r"outside its bounds at theta\[0\] \(value 2, .*upper 1"),
        ({"method": "subset", "simulations": 1_005}, r"pass simulations=1000"),
        ({"method": "subset", "p0": 0.7}, r"p0 must be in \(0, 0.5\]"),
        ({"method": "subset", "chunk_size": 1_000}, "chunk_size is an option of method='mc'"),
        ({"method": "is", "defensive": 0.0}, r"defensive must be in \(0, 1\), e.g. 0.1; got 0.0"),
        ({"method": "is", "defensive": 1.0}, r"defensive must be in \(0, 1\)"),
        ({"method": "is", "components": 0}, "components must be a positive integer, got 0"),
        ({"method": "is", "fit_size": 1}, r"fit_size must be at least 2 \(draws per level\)"),
        ({"method": "is", "p0": 0.7}, r"p0 must be in \(0, 0.5\]"),
        ({"method": "is", "chunk_size": 1_500}, "chunk_size must be a multiple of 1000"),
        (
            {"method": "is", "simulations": 1_500, "fit_size": 1_000},
            r"simulations=1500 leaves no room .* pass simulations=2000 or more",
        ),
        (
            {"method": "is", "proposal_scale": 0.5},
            r"proposal_scale is an option of method='subset', not of method='is'",
        ),
        ({"method": "mc", "defensive": 0.1}, "defensive is an option of method='is'"),
    ],
)
def test_bad_input_is_refused_before_any_simulation(normals, options, message):
    options = dict(options)
    design = options.pop("design", normals.design)
    arguments = {"key": jax.random.key(0), "metric": "cost", "threshold": 1.0, **options}
    with pytest.raises(ValueError, match=message):
        assay.failure_probability(normals, design, **arguments)


def test_mc_on_the_toy_case_agrees_with_its_metric():
    problem = toy.problem()
    key = jax.random.key(0)
    result = assay.failure_probability(
        problem, problem.design, key=key, metric="peak", threshold=1.4, simulations=BLOCK
    )
    # One block, drawn from fold_in(key, 0); about 1% of the toy's peaks are above 1.4.
    draws = problem.sample_exogenous(jax.random.fold_in(key, 0), BLOCK)
    expected = np.sum(np.asarray(problem.evaluate(problem.design, draws, "peak")) > 1.4)
    assert result.failures == int(expected) > 0


def test_importance_sampling_finds_a_rare_probability_with_few_simulations(normals):
    truth = 1e-5
    result = assay.failure_probability(
        normals,
        normals.design,
        key=jax.random.key(0),
        metric="cost",
        threshold=_threshold(truth),
        method="is",
        simulations=20_000,
    )
    # Over keys 0-99, the estimates' spread (standard deviation over mean) was 0.018 and the
    # stated coefficient of variation 0.018 on average; four of them are 7%.
    assert abs(result.estimate / truth - 1.0) < 4 * 0.018
    assert result.lower < truth < result.upper
    assert result.method == "is" and not result.exact and result.reached
    assert result.simulations == 20_000 and result.coefficient_of_variation < 0.03
    # Three cross-entropy levels of 1,000 draws, the last at the threshold; the estimate's
    # 17,000 runs had about 9,000 failures, worth over 1,000 equally weighted ones.
    assert len(result.levels) == 3 and result.levels[-1] == _threshold(truth)
    assert result.failures > 5_000 and result.effective_sample_size > 1_000
    # Crude Monte Carlo would need (1 - p) / (p δ²) runs for the same coefficient of variation
    # δ: over 10^8, where importance sampling ran 20,000.
    assert (1.0 - truth) / (truth * result.coefficient_of_variation**2) > 1e8


def test_importance_sampling_intervals_hold_at_their_confidence(normals):
    # 100 keys at p = 1e-3 with 4,000 runs each (2,000 or fewer for the fitting, 500 a
    # level). Over keys 0-299 the 95% interval held in 94.7% (and at p = 1e-5 with 20,000 runs
    # in 96 of keys 0-99). If it holds in 95%, 88 or fewer of 100 has probability 0.004.
    truth = 1e-3
    held = sum(
        result.lower <= truth <= result.upper
        for result in (
            assay.failure_probability(
                normals,
                normals.design,
                key=jax.random.key(seed),
                metric="cost",
                threshold=_threshold(truth),
                method="is",
                simulations=4_000,
                fit_size=500,
            )
            for seed in range(100)
        )
    )
    assert held > 88


def test_importance_sampling_covers_both_modes_of_a_two_sided_failure():
    # |a| + offset > t fails for a far above 0 and far below: two modes, each of half the
    # probability, that a single Gaussian would cover only by spanning the prior's centre.
    problem = assay.DesignProblem(
        jnp.array([OFFSET]),
        exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: jnp.abs(phi["a"]) + 0.0 * phi["b"] + theta[0],
        cost=lambda trace: trace,
        upper=jnp.array([1.0]),
    )
    truth = 1e-5
    result = assay.failure_probability(
        problem,
        problem.design,
        key=jax.random.key(0),
        metric="cost",
        threshold=OFFSET + float(scipy.stats.norm.isf(truth / 2.0)),
        method="is",
        simulations=4_000,
        fit_size=500,
    )
    # Over keys 0-49 the spread was 0.049 and every interval held the truth; a proposal on
    # one mode only would estimate half of it (and miss it by far more than four spreads).
    assert abs(result.estimate / truth - 1.0) < 4 * 0.049
    assert result.lower < truth < result.upper and result.reached


def test_importance_sampling_weighs_a_name_in_unconstrained_coordinates():
    # Beta(1, 1) is uniform on (0, 1), but NumPyro has no icdf for a Beta: b keeps its logit
    # coordinate, whose prior density relative to N(0, 1) enters every weight.
    problem = _sum_problem(dist.Beta(1.0, 1.0))
    assert standard_normal_space(problem, "is").unconstrained == ("b",)
    truth = _bounded_exact(4.0)  # 3.8e-4
    result = assay.failure_probability(
        problem,
        problem.design,
        key=jax.random.key(0),
        metric="cost",
        threshold=4.0 + OFFSET,
        method="is",
        simulations=4_000,
        fit_size=500,
    )
    assert result.lower < truth < result.upper and result.coefficient_of_variation < 0.1


def test_importance_sampling_warns_when_few_failures_carry_the_estimate(normals, caplog):
    # One cross-entropy level of 500 draws ends far below the threshold of p = 1e-5, so the
    # proposal rarely fails and its failures carry large weights.
    with caplog.at_level("WARNING", logger="assay.failure"):
        result = assay.failure_probability(
            normals,
            normals.design,
            key=jax.random.key(0),
            metric="cost",
            threshold=_threshold(1e-5),
            method="is",
            simulations=4_000,
            fit_size=500,
            max_levels=1,
        )
    assert not result.reached and len(result.levels) == 1
    assert result.effective_sample_size < 100
    assert "effective sample size of the failing draws" in caplog.text
    assert "did not reach the threshold" in caplog.text
    # The interval is then Hoeffding's for summands in [0, 1 / defensive] over the 3,500 runs
    # left after the fitting's 500: valid whatever the weights, so it holds the truth.
    half = math.sqrt(math.log(2.0 / 0.05) / (2.0 * 3_500)) / 0.1
    assert result.upper == pytest.approx(min(1.0, result.estimate + half), rel=1e-12)
    assert result.lower == max(0.0, result.estimate - half) and result.lower <= 1e-5


def test_importance_sampling_does_not_depend_on_the_chunk_size(normals):
    results = [
        assay.failure_probability(
            normals,
            normals.design,
            key=jax.random.key(1),
            metric="cost",
            threshold=_threshold(1e-3),
            method="is",
            simulations=4_000,
            fit_size=500,
            chunk_size=chunk,
        )
        for chunk in (1_000, 10_000)
    ]
    assert results[0] == results[1]


def test_every_method_refuses_a_metric_that_is_not_finite():
    # The metric is NaN wherever a > 2 (2.3% of draws): a failure there is undecidable.
    problem = assay.DesignProblem(
        jnp.array([OFFSET]),
        exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: jnp.where(phi["a"] > 2.0, jnp.nan, phi["a"] + phi["b"]),
        cost=lambda trace: trace,
        upper=jnp.array([1.0]),
    )
    settings = dict(key=jax.random.key(0), metric="cost", threshold=3.0)
    for method in ("mc", "subset", "is"):
        with pytest.raises(ValueError, match=r"'cost' is not finite .* make the metric finite"):
            assay.failure_probability(problem, problem.design, method=method, **settings)
    with pytest.raises(ValueError, match=r"'cost' is not finite at draw .* of the pilot draws"):
        assay.falsify(problem, problem.design, method="mala", chains=4, steps=32, **settings)
