import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from assay.blocks.trig import sincos


def ulps(got, expected):
    """|got - expected| in units of the spacing of float64 at |expected| (0 counts as 2^-1074)."""
    got, expected = np.asarray(got, np.float64), np.asarray(expected, np.float64)
    return np.abs(got - expected) / np.spacing(np.abs(expected))


@pytest.mark.parametrize("scale", [1e-8, 1.0, 10.0, 1e3, 1e5])
def test_float64_within_one_ulp_of_numpy(scale):
    x = np.random.default_rng(0).uniform(-scale, scale, 20_000)
    sine, cosine = jax.jit(sincos)(jnp.asarray(x))
    assert ulps(sine, np.sin(x)).max() <= 1.0
    assert ulps(cosine, np.cos(x)).max() <= 1.0


def test_quadrant_boundaries_and_exact_values():
    x = np.array([0.0, -0.0, np.pi / 4, np.pi / 2, np.pi, 3 * np.pi / 2, -np.pi / 2, 2 * np.pi])
    sine, cosine = sincos(jnp.asarray(x))
    np.testing.assert_allclose(sine, np.sin(x), rtol=0, atol=4e-16)
    np.testing.assert_allclose(cosine, np.cos(x), rtol=0, atol=4e-16)
    assert float(sincos(jnp.array(0.0))[1]) == 1.0


def test_large_arguments_error_is_the_size_of_the_arguments_rounding():
    x = np.random.default_rng(1).uniform(1e6, 1e9, 5_000)
    sine, cosine = sincos(jnp.asarray(x))
    bound = 4 * np.spacing(x)
    assert np.all(np.abs(np.asarray(sine) - np.sin(x)) <= bound)
    assert np.all(np.abs(np.asarray(cosine) - np.cos(x)) <= bound)


def test_non_finite_inputs_give_nan():
    sine, cosine = sincos(jnp.array([np.inf, -np.inf, np.nan]))
    assert np.all(np.isnan(sine)) and np.all(np.isnan(cosine))


def float32_ulps(got, expected):
    """|got - expected| in units of the spacing of float32 at |expected|."""
    spacing = np.spacing(np.abs(expected).astype(np.float32)).astype(np.float64)
    return np.abs(np.asarray(got, np.float64) - expected) / spacing


@pytest.mark.parametrize("scale", [1.0, 10.0, 100.0])
def test_float32_within_two_ulp_of_the_exact_values(scale):
    x = np.random.default_rng(2).uniform(-scale, scale, 20_000).astype(np.float32)
    sine, cosine = jax.jit(sincos)(jnp.asarray(x))
    assert sine.dtype == jnp.float32 and cosine.dtype == jnp.float32
    exact = x.astype(np.float64)
    assert float32_ulps(sine, np.sin(exact)).max() <= 2.0
    assert float32_ulps(cosine, np.cos(exact)).max() <= 2.0


def test_float32_absolute_error_below_1e_7_up_to_1e5():
    x = np.random.default_rng(3).uniform(-1e5, 1e5, 20_000).astype(np.float32)
    sine, cosine = jax.jit(sincos)(jnp.asarray(x))
    exact = x.astype(np.float64)
    assert np.abs(np.asarray(sine, np.float64) - np.sin(exact)).max() < 1e-7
    assert np.abs(np.asarray(cosine, np.float64) - np.cos(exact)).max() < 1e-7


def test_float32_non_finite_inputs_give_nan_and_zero_is_exact():
    sine, cosine = sincos(jnp.array([np.inf, -np.inf, np.nan], jnp.float32))
    assert np.all(np.isnan(sine)) and np.all(np.isnan(cosine))
    sine, cosine = sincos(jnp.array([0.0, -0.0], jnp.float32))
    assert np.array_equal(sine, [0.0, 0.0]) and np.array_equal(cosine, [1.0, 1.0])


def test_float16_uses_the_library_functions():
    x = jnp.linspace(-10, 10, 101, dtype=jnp.float16)
    sine, cosine = sincos(x)
    np.testing.assert_array_equal(sine, jnp.sin(x))
    np.testing.assert_array_equal(cosine, jnp.cos(x))


def test_derivatives_are_cos_and_minus_sin():
    x = jnp.linspace(-7.0, 7.0, 29)
    np.testing.assert_allclose(jax.vmap(jax.grad(lambda t: sincos(t)[0]))(x), np.cos(x), atol=1e-15)
    np.testing.assert_allclose(
        jax.vmap(jax.grad(lambda t: sincos(t)[1]))(x), -np.sin(x), atol=1e-15
    )
    check_grads(lambda t: sincos(t)[0] * sincos(2 * t)[1], (jnp.array(0.7),), order=2)


def test_integers_are_taken_as_floats():
    sine, _ = sincos(jnp.array([0, 1]))
    np.testing.assert_allclose(sine, np.sin([0.0, 1.0]), rtol=1e-15)
