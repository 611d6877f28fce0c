"""`assay.falsify` on problems whose failures are known in closed form.

Two standard normals a, b and the metric a + b: the failures a + b > t lie beyond the line
a + b = t, and the most likely of them is a = b = t / 2. In the quench the chains target the
prior times sigmoid((a + b - t) / s) (tau = 1), so u = a + b has the density
exp(-u² / 4) sigmoid((u - t) / s) and v = (a - b) / sqrt(2) stays a standard normal: the
failing draws' mean of a and b is E[u | u > t] / 2 under that density, computed here by
quadrature, and their spread gives the tolerance. With a uniform name in place of b, the same
holds for the bounded coordinate through its logit. The metric max(a, -a) fails on two
half-planes, a > t and a < -t: two modes.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
import scipy.integrate
import scipy.special
import scipy.stats

import assay

RARE = 5.0
"""P(a + b > 5) = 1 - Φ(5 / sqrt(2)) = 2.0e-4."""

TRACES = []
"""One entry per trace of the normal problem's simulator (a compile counter)."""


def _simulate(theta, phi):
    TRACES.append(None)
    return phi["a"] + phi["b"] + theta[0]


@pytest.fixture(scope="module")
def normals():
    return assay.DesignProblem(
        jnp.array([0.0]),
        exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Normal(0.0, 1.0)},
        simulate=_simulate,
        cost=lambda trace: trace,
        upper=jnp.array([1.0]),
    )


def _search(problem, method, threshold=RARE, **options):
    return assay.falsify(
        problem,
        problem.design,
        key=jax.random.key(1),
        metric="cost",
        threshold=threshold,
        method=method,
        **options,
    )


@pytest.fixture(scope="module")
def searches(normals):
    return {
        "mala": _search(normals, "mala", chains=16, steps=200),
        "hmc": _search(normals, "hmc", chains=16, steps=100, integration_steps=4),
        "random": _search(normals, "random", chains=64, steps=400),
    }


def _tilted_moments(density, lower: float, upper: float) -> tuple[float, float]:
    """Mean and standard deviation of an unnormalized density on (lower, upper)."""
    mass = scipy.integrate.quad(density, lower, upper)[0]
    mean = scipy.integrate.quad(lambda u: u * density(u), lower, upper)[0] / mass
    second = scipy.integrate.quad(lambda u: u * u * density(u), lower, upper)[0] / mass
    return mean, math.sqrt(second - mean * mean)


@pytest.mark.parametrize("method", ["mala", "hmc"])
def test_gradient_chains_end_near_the_most_likely_failure(searches, method):
    result = searches[method]
    s = result.scale
    mean_u, sd_u = _tilted_moments(
        lambda u: math.exp(-u * u / 4.0) * scipy.special.expit((u - RARE) / s), RARE, RARE + 10
    )
    a, b = result.exogenous["a"], result.exogenous["b"]
    assert result.failures > 100 and np.all(result.values > RARE)
    np.testing.assert_allclose(result.values, a + b)
    # Each chain's mean has a variance at most the draws' variance, and the chains are
    # independent: the mean over chains is within 4 of its standard errors.
    sd_a = math.sqrt(sd_u**2 / 4.0 + 0.5)
    tolerance = 4.0 * sd_a / math.sqrt(result.chains)
    assert abs(a.mean() - mean_u / 2.0) < tolerance
    assert abs(b.mean() - mean_u / 2.0) < tolerance
    assert abs(mean_u / 2.0 - RARE / 2.0) < 0.25  # the mean is near the most likely failure
    # One mode holds nearly all draws (a chain left far out along the line a + b = t may make
    # a small one). Its representative is the most likely failing draw: near (t / 2, t / 2),
    # where hundreds of draws from a density of spread about 0.7 around it leave one within 0.3.
    mode = result.modes[0]
    assert mode.size > 0.9 * result.failures and mode.mass > 0.99
    assert abs(mode.representative["a"] - RARE / 2) < 0.3
    assert abs(mode.representative["b"] - RARE / 2) < 0.3
    assert mode.log_prior == result.log_prior.max()
    np.testing.assert_allclose(
        result.log_prior, scipy.stats.norm.logpdf(a) + scipy.stats.norm.logpdf(b)
    )
    assert np.all((result.acceptance > 0.3) & (result.acceptance < 0.95))
    # Split R-hat of 50 against 50 correlated states is noisy: most chains have settled.
    assert np.all(np.isfinite(result.split_rhat)) and np.median(result.split_rhat) < 1.3


def test_gradient_chains_find_far_more_failures_per_simulation_than_random(searches):
    random = searches["random"]
    assert random.acceptance.size == 0 and math.isnan(random.scale)
    assert random.simulations == 256 + 64 * 400
    probability = float(scipy.stats.norm.sf(RARE / math.sqrt(2.0)))
    # Random sampling finds failures at the rate p; its count here is a Poisson draw near it.
    assert random.failures <= 5.0 * probability * random.simulations + 5
    per_random = max(random.failures, 1) / random.simulations
    for method in ("mala", "hmc"):
        result = searches[method]
        rate = result.failures / result.simulations
        assert rate > 20.0 * per_random and rate > 100.0 * probability, (method, rate)


def test_simulations_are_counted_and_compiled_once(normals, searches):
    result = searches["mala"]
    # pilot + chains * (stage starts + steps) + the re-simulated candidates, chains at a time
    chain_runs = 256 + 16 * (8 + 200)
    assert chain_runs < result.simulations <= chain_runs + result.failures + 2 * 16 + 16 * 100
    hmc = searches["hmc"]
    assert hmc.simulations > 256 + 16 * (8 + 100 * 4)
    traced = len(TRACES)
    again = assay.falsify(
        normals,
        normals.design,
        key=jax.random.key(7),
        metric="cost",
        threshold=4.0,
        chains=16,
        steps=200,
    )
    assert len(TRACES) == traced  # a new key and threshold: nothing traced again
    assert np.all(again.values > 4.0)
    assert again.to_dict()["failures"] == again.failures


def test_rmh_searches_a_bounded_name():
    problem = assay.DesignProblem(
        jnp.array([0.0]),
        exogenous={"a": dist.Normal(0.0, 1.0), "u": dist.Uniform(0.0, 1.0)},
        simulate=lambda theta, phi: phi["a"] + phi["u"] + theta[0],
        cost=lambda trace: trace,
        upper=jnp.array([1.0]),
    )
    t = 3.5
    result = assay.falsify(
        problem,
        problem.design,
        key=jax.random.key(2),
        metric="cost",
        threshold=t,
        method="rmh",
        chains=16,
        steps=300,
    )
    u = result.exogenous["u"]
    assert result.failures > 50 and np.all((u > 0) & (u < 1)) and np.all(result.values > t)
    s = result.scale

    def density(w):  # the quench's target for u, restricted to failures a + u > t
        tilt = scipy.integrate.quad(
            lambda a: scipy.stats.norm.pdf(a) * scipy.special.expit((a + w - t) / s),
            t - w,
            t - w + 10,
        )
        return tilt[0]

    mean_u, sd_u = _tilted_moments(density, 0.0, 1.0)
    assert mean_u > 0.6  # failures favour a large u
    assert abs(u.mean() - mean_u) < 4.0 * sd_u / math.sqrt(result.chains)
    assert np.all((result.acceptance > 0.05) & (result.acceptance < 0.6))


def test_modes_finds_both_failure_regions():
    problem = assay.DesignProblem(
        jnp.array([0.0]),
        exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: jnp.maximum(phi["a"], -phi["a"]) + theta[0] * phi["b"],
        cost=lambda trace: trace,
        upper=jnp.array([1.0]),
    )
    t = 3.0
    result = assay.falsify(
        problem,
        problem.design,
        key=jax.random.key(3),
        metric="cost",
        threshold=t,
        chains=16,
        steps=200,
    )
    assert result.radius == pytest.approx(math.sqrt(2.0) + 2.0)
    first, second = result.modes[:2]
    sides = sorted([first.representative["a"], second.representative["a"]])
    # Each mode's most likely failure is just beyond its edge, |a| = t, at b near 0.
    assert -t - 0.3 < sides[0] < -t and t < sides[1] < t + 0.3
    assert min(first.mass, second.mass) > 0.1
    assert sum(m.mass for m in result.modes) == pytest.approx(1.0)
    assert sum(m.size for m in result.modes) == result.failures
    for index, mode in enumerate(result.modes):
        members = result.exogenous["a"][result.labels == index]
        assert np.all(np.sign(members) == np.sign(mode.representative["a"]))
        assert result.exogenous["a"][mode.index] == mode.representative["a"]


def test_bad_input_is_refused_before_any_simulation(normals):
    def refused(match, problem=normals, **changes):
        arguments = {"key": jax.random.key(0), "metric": "cost", "threshold": 1.0, **changes}
        with pytest.raises(ValueError, match=match):
            assay.falsify(problem, problem.design, **arguments)

    refused(r"unknown method 'nuts'; choose one of \['mala', 'hmc', 'rmh', 'random'\]",
            method="nuts")  # fmt: skip
    refused("threshold must be a finite number", threshold=math.inf)
    refused("unknown metric 'peak'", metric="peak")
    refused("metric must be a metric's name", metric=1)
    refused("integration_steps is an option of method='hmc'", integration_steps=4)
    refused("scale is an option of the Markov chain methods", method="random", scale=0.1)
    refused("pilot must be at least chains", chains=64, pilot=32)
    refused("chains must be a positive integer", chains=0)
    refused(r"tempering must be in \[0, 1\)", tempering=1.0)
    refused("stages=8 is more than the 5 tempering steps", steps=10)
    refused("tau must be positive", tau=-1.0)
    with pytest.raises(ValueError, match="outside its bounds"):
        assay.falsify(
            normals, jnp.array([2.0]), key=jax.random.key(0), metric="cost", threshold=1.0
        )
    coin = assay.DesignProblem(
        jnp.array([0.0]),
        exogenous={"a": dist.Normal(0.0, 1.0), "c": dist.Bernoulli(0.5)},
        simulate=lambda theta, phi: phi["a"] + phi["c"],
        cost=lambda trace: trace,
    )
    refused(r"'c' has a discrete support.*assay.failure_probability\(method='mc'\)", coin)
