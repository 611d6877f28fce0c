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


@pytest.mark.parametrize("bound", [0.5, np.float64(0.5), jnp.array(0.5), np.array(0.5)])
def test_one_number_bounds_every_entry(bound):
    problem = make(design={"gain": jnp.array(1.0), "offset": jnp.ones(2)}, lower=bound, upper=2.0)
    lower, upper = problem.flat_bounds()
    np.testing.assert_array_equal(lower, [0.5, 0.5, 0.5])
    np.testing.assert_array_equal(upper, [2.0, 2.0, 2.0])


def test_a_leaf_bound_may_be_a_list_or_none():
    problem = make(lower={"gain": None, "offset": [0.0, -1.0]})
    np.testing.assert_array_equal(problem.flat_bounds()[0], [-np.inf, 0.0, -1.0])


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"lower": {"gain": 0.0}}, r"one number \(the bound of every entry\).*present keys"),
        ({"lower": [0.0, 0.0]}, "one number"),
        ({"lower": {"gain": 0.0, "offset": [0.0, 0.0, 0.0]}}, r"bound of offset has shape \(3,\)"),
        ({"upper": {"gain": None, "offset": jnp.array([1.0, jnp.nan])}}, "bound of offset .*NaN"),
        (
            {"lower": {"gain": 0.0, "offset": jnp.array([0.0, 1.0])}, "upper": 0.5},
            r"above upper bound for offset\[1\] \(lower 1, upper 0.5\)$",
        ),
        (
            {"lower": 0.0, "design": {"gain": jnp.array(1.0), "offset": jnp.array([0.5, -2.0])}},
            r"outside its bounds at offset\[1\] \(value -2, lower 0, upper inf\)$",
        ),
        (
            {"design": {"gain": jnp.array(1.0), "offset": jnp.array([0.0, jnp.inf])}},
            r"non-finite entries: offset\[1\]=inf$",
        ),
        (
            {
                "design": {"gain": jnp.array(1.0), "offset": jnp.array([0.0, 3.0])},
                "upper": 2.0,
                "design_names": ("k", "x", "y"),
            },
            r"outside its bounds at y \(value 3, lower -inf, upper 2\)$",
        ),
    ],
)
def test_bound_and_design_errors_name_the_entries(overrides, message):
    with pytest.raises(ValueError, match=message):
        make(**overrides)


@pytest.mark.parametrize(
    ("design", "where"),
    [([1.0, 2.0], "the design is"), ({"gain": jnp.array(1.0), "offset": (0.0, 1.0)}, "offset is")],
)
def test_a_list_of_numbers_as_design_gets_the_jnp_array_hint(design, where):
    with pytest.raises(ValueError, match=rf"{where} a Python list .*jnp\.array\(\[1\.0, 2\.0\]\)"):
        make(design=design)


def test_a_list_of_arrays_is_a_design():
    problem = make(
        design=[jnp.array(1.0), jnp.zeros(2)], simulate=lambda theta, phi: theta[0] * phi["a"]
    )
    assert problem.entry_names == ("theta[0]", "theta[1][0]", "theta[1][1]")
    assert isinstance(problem.unflatten(problem.flatten(problem.design)), list)


def test_unflatten_of_a_wrong_size_lists_the_entries():
    with pytest.raises(ValueError, match=r"one value per entry \(gain, offset\[0\], offset\[1\]\)"):
        make().unflatten(jnp.zeros(5))


@pytest.mark.parametrize(
    ("key", "message"),
    [
        (0, r"got the integer 0: pass jax\.random\.key\(0\)"),
        (np.int64(7), r"pass jax\.random\.key\(7\)"),
        (jnp.array(3), r"\(jax\.random\.key\(3\)\), got an array of dtype int"),
        (jnp.zeros(3), r"\(jax\.random\.key\(seed\)\), got an array of dtype float"),
        (None, "key is required"),
        (jax.random.split(jax.random.key(0), 2), r"key array of shape \(2,\)"),
    ],
)
def test_a_seed_or_other_non_key_gets_the_key_hint(key, message):
    with pytest.raises(ValueError, match=message):
        assay.problem.check_key(key)
    with pytest.raises(ValueError, match=message):
        make().sample_exogenous(key, 2)


def test_a_raw_key_draws_as_its_typed_key():
    problem = make()
    raw = problem.sample_exogenous(jax.random.PRNGKey(3), 4)
    typed = problem.sample_exogenous(jax.random.wrap_key_data(jax.random.PRNGKey(3)), 4)
    assert all(np.array_equal(raw[name], typed[name]) for name in raw)


def test_format_draw_shows_large_arrays_by_shape_and_range():
    phis = {"noise": jnp.arange(24.0).reshape(2, 4, 3), "mass": jnp.array([1.0, 2.0])}
    assert assay.problem.format_draw(phis, 1) == "mass=2, noise=array of shape (4, 3) in [12, 23]"
    assert assay.problem.format_draw(phis, 0, names=["mass"]) == "mass=1"
