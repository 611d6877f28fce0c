import jax
import jax.numpy as jnp
import numpy as np
import pytest

from assay.blocks.fusion import compute_once


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_finite_values_come_back_exactly(dtype):
    finfo = np.finfo(dtype)
    x = np.array([0.0, -0.0, 1.5, -3.25, finfo.max, -finfo.max, finfo.tiny, -finfo.tiny])
    got = np.asarray(jax.jit(compute_once)(jnp.asarray(x, dtype)))
    assert got.dtype == dtype
    np.testing.assert_array_equal(got, x.astype(dtype))
    np.testing.assert_array_equal(np.signbit(got), np.signbit(x))


def test_non_finite_values_become_nan():
    got = np.asarray(compute_once(jnp.array([np.inf, -np.inf, np.nan])))
    assert np.isnan(got).all()


def test_pytrees_keep_their_structure():
    got = compute_once({"a": jnp.array([1.0, 2.0]), "b": (jnp.array(3.0),)})
    assert jax.tree.structure(got) == jax.tree.structure({"a": 0, "b": (0,)})
    np.testing.assert_array_equal(got["a"], [1.0, 2.0])


def test_integers_are_refused_with_a_hint():
    with pytest.raises(TypeError, match=r"floating-point.*convert"):
        compute_once(jnp.arange(3))


def test_derivatives_pass_through_unchanged():
    def f(x):
        return jnp.sum(compute_once(jnp.sin(x)) * x)

    x = jnp.array([0.3, -1.2, 2.0])
    np.testing.assert_array_equal(jax.grad(f)(x), jax.grad(lambda x: jnp.sum(jnp.sin(x) * x))(x))
    tangent = jax.jvp(compute_once, (x,), (jnp.array([1.0, -2.0, 0.5]),))[1]
    np.testing.assert_array_equal(tangent, [1.0, -2.0, 0.5])
    # Second derivatives too: the tangent rule is itself differentiable.
    assert float(jax.grad(jax.grad(lambda t: compute_once(t**3)))(2.0)) == 12.0
