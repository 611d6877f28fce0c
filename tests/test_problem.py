import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

import assay


def simulate(theta, phi):
    return theta["gain"] * phi["a"] + jnp.sum(phi["b"])


def make(**overrides):
    arguments = dict(
        exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Uniform(0.0, 1.0).expand([3]).to_event(1)},
        simulate=simulate,
        cost=lambda trace: trace**2,
    )
    arguments.update(overrides)
    design = arguments.pop("design", {"gain": jnp.array(1.0), "offset": jnp.zeros(2)})
    return assay.DesignProblem(design, **arguments)


def test_sample_exogenous_shapes_and_determinism(key):
    problem = make()
    phis = problem.sample_exogenous(key, 5)
    assert phis["a"].shape == (5,)
    assert phis["b"].shape == (5, 3)
    again = problem.sample_exogenous(key, 5)
    assert all(np.array_equal(phis[name], again[name]) for name in phis)


def test_adding_a_name_keeps_the_draws_of_others(key):
    base = make(exogenous={"a": dist.Normal(0.0, 1.0)}, simulate=lambda t, p: p["a"])
    more = make(
        exogenous={"a": dist.Normal(0.0, 1.0), "z": dist.Normal(0.0, 1.0)},
        simulate=lambda t, p: p["a"],
    )
    assert np.array_equal(base.sample_exogenous(key, 4)["a"], more.sample_exogenous(key, 4)["a"])


def test_freeze_returns_a_new_problem_with_fixed_values(key):
    problem = make()
    frozen = problem.freeze(a=2.0)
    assert problem.frozen == {}
    phis = frozen.sample_exogenous(key, 4)
    assert np.all(phis["a"] == 2.0)
    assert frozen.varying == ["b"]
    assert not np.all(phis["b"] == phis["b"][:1])


def test_freezing_keeps_the_draws_of_the_other_names(key):
    problem = make()
    assert np.array_equal(
        problem.sample_exogenous(key, 4)["b"], problem.freeze(a=0.0).sample_exogenous(key, 4)["b"]
    )


def shared_sampler(key, n):
    # "b" takes the quantile of "a"'s normal draw in every component: a dependent pair.
    a = jax.random.normal(key, (n,))
    return {"a": a, "b": jnp.broadcast_to(jax.scipy.stats.norm.cdf(a)[:, None], (n, 3))}


def test_a_sampler_draws_the_names_jointly_and_frozen_names_stay_frozen(key):
    problem = make(sampler=shared_sampler)
    phis = problem.sample_exogenous(key, 6)
    np.testing.assert_allclose(phis["b"][:, 1], jax.scipy.stats.norm.cdf(phis["a"]), rtol=1e-12)
    frozen = problem.freeze(b=[0.1, 0.2, 0.3]).sample_exogenous(key, 6)
    np.testing.assert_array_equal(frozen["b"], np.tile([0.1, 0.2, 0.3], (6, 1)))
    np.testing.assert_array_equal(frozen["a"], phis["a"])


@pytest.mark.parametrize(
    ("sampler", "match"),
    [
        (lambda key, n: {"a": jnp.zeros(n)}, r"every exogenous name \['a', 'b'\], got \['a'\]"),
        (
            lambda key, n: {"a": jnp.zeros(n), "b": jnp.zeros(n)},
            r"'b' with shape \(6,\), expected \(6, 3\)",
        ),
        (lambda key, n: [1, 2], "got list"),
    ],
)
def test_a_sampler_with_missing_names_or_wrong_shapes_is_an_error(key, sampler, match):
    with pytest.raises(ValueError, match=match):
        make(sampler=sampler).sample_exogenous(key, 6)


def test_a_sampler_that_is_not_a_function_is_an_error():
    with pytest.raises(ValueError, match="sampler must be a function"):
        make(sampler=3)


def test_objective_is_mean_plus_weighted_unbiased_variance(key):
    problem = make()
    phis = problem.sample_exogenous(key, 64)
    costs = np.asarray(problem.evaluate(problem.design, phis))
    expected = costs.mean() + 0.3 * costs.var(ddof=1)
    assert float(problem.objective(problem.design, phis, 0.3)) == pytest.approx(expected, rel=1e-12)


def test_chunked_evaluation_equals_vectorized(key):
    problem = make()
    phis = problem.sample_exogenous(key, 50)
    whole = problem.evaluate(problem.design, phis)
    chunked = problem.evaluate(problem.design, phis, chunk_size=16)
    np.testing.assert_allclose(chunked, whole, rtol=1e-14)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"lower": {"gain": 0.0}}, "same structure"),
        ({"lower": {"gain": 2.0, "offset": None}}, "outside its bounds"),
        ({"lower": {"gain": 0.0, "offset": 1.0}, "upper": {"gain": 2.0, "offset": 0.0}}, "above"),
        ({"exogenous": {"a": 3.0}}, "numpyro"),
        ({"exogenous": {}}, "non-empty"),
        ({"design": {"gain": jnp.array(1)}}, "float"),
        ({"design": jnp.array([jnp.nan])}, "non-finite"),
        ({"cost": "not a function"}, "function"),
    ],
)
def test_bad_problems_are_explained(overrides, message):
    with pytest.raises(ValueError, match=message):
        make(**overrides)


def test_freeze_unknown_name_or_wrong_shape():
    problem = make()
    with pytest.raises(ValueError, match="known names"):
        problem.freeze(c=1.0)
    with pytest.raises(ValueError, match="shape"):
        problem.freeze(b=jnp.zeros(4))


def test_non_scalar_metric_is_an_error(key):
    problem = make(cost=lambda trace: jnp.stack([trace, trace]))
    with pytest.raises(ValueError, match="scalar"):
        problem.evaluate(problem.design, problem.sample_exogenous(key, 2))


def test_flat_round_trip_and_bounds():
    problem = make(lower={"gain": 0.0, "offset": None}, upper={"gain": None, "offset": 1.0})
    lower, upper = problem.flat_bounds()
    np.testing.assert_array_equal(lower, [0.0, -np.inf, -np.inf])
    np.testing.assert_array_equal(upper, [np.inf, 1.0, 1.0])
    flat = problem.flatten(problem.design)
    rebuilt = problem.unflatten(flat)
    assert jax.tree_util.tree_structure(rebuilt) == jax.tree_util.tree_structure(problem.design)
    with pytest.raises(ValueError, match="shape"):
        problem.unflatten(jnp.zeros(5))
