import jax
import jax.numpy as jnp
import numpy as np
import pytest

from assay.blocks.navigation import (
    navigation_gradient,
    navigation_value,
    navigation_value_and_gradient,
    nearest_obstacle,
)

CENTERS = np.array([(-1.5 - 0.01 * k, s * (0.4 + 0.1 * k)) for s in (1.0, -1.0) for k in range(6)])
RADIUS = 0.2


def reference_value(p):
    """V with the minimum over the clipped clearances, in numpy."""
    clearance = np.maximum(np.sum((p - CENTERS) ** 2, axis=1) - RADIUS**2, 0.005)
    return 2.0 * p @ p + 0.05 / np.min(clearance)


POINTS = [(-2.2, 0.5), (-1.0, 0.0), (-1.45, 0.21), (0.3, -0.7), (-1.5, 0.4)]


@pytest.mark.parametrize("p", POINTS)
def test_value_matches_min_over_clipped_clearances(p):
    got = navigation_value(jnp.array(p), CENTERS, RADIUS)
    np.testing.assert_allclose(got, reference_value(np.array(p)), rtol=1e-13)


@pytest.mark.parametrize("p", [(-2.2, 0.5), (-1.0, 0.05), (0.3, -0.7), (-1.8, -0.1)])
def test_gradient_matches_autodiff_and_finite_differences(p):
    p = jnp.array(p)
    value, grad = navigation_value_and_gradient(p, CENTERS, RADIUS)
    np.testing.assert_allclose(value, navigation_value(p, CENTERS, RADIUS))
    np.testing.assert_allclose(grad, jax.grad(navigation_value)(p, CENTERS, RADIUS), rtol=1e-12)
    eps = 1e-6
    fd = [
        (reference_value(np.asarray(p) + e) - reference_value(np.asarray(p) - e)) / (2 * eps)
        for e in eps * np.eye(2)
    ]
    np.testing.assert_allclose(grad, fd, rtol=1e-6)


def test_clipped_barrier_has_only_the_attraction_gradient():
    p = jnp.array([-1.5, 0.42])  # inside the obstacle at (-1.5, 0.4): clearance clipped
    np.testing.assert_allclose(navigation_gradient(p, CENTERS, RADIUS), 4.0 * p)


def test_nearest_index_matches_argmin_first_on_ties():
    rng = np.random.default_rng(0)
    for p in rng.uniform([-3.0, -1.0], [0.0, 1.0], size=(50, 2)):
        index, center = nearest_obstacle(jnp.array(p), CENTERS)
        expected = np.argmin(np.sum((p - CENTERS) ** 2, axis=1))
        assert int(index) == expected
        np.testing.assert_array_equal(center, CENTERS[expected])
    tie = np.array([[1.0, 0.0], [-1.0, 0.0]])
    assert int(nearest_obstacle(jnp.zeros(2), tie)[0]) == 0


def test_many_obstacles_use_argmin_path():
    centers = np.stack([np.linspace(-3, 3, 40), np.zeros(40)], axis=1)
    index, _ = nearest_obstacle(jnp.array([1.0, 0.2]), centers)
    assert int(index) == np.argmin(np.abs(centers[:, 0] - 1.0))


def test_jit_matches_eager_along_a_path():
    # A path that sweeps through the doorway, where the nearest obstacle switches often.
    path = np.stack([np.linspace(-2.2, 0.0, 60), 0.5 * np.cos(np.linspace(0, 7, 60))], axis=1)
    jitted = jax.jit(lambda p: navigation_value_and_gradient(p, CENTERS, RADIUS))
    for p in path:
        eager_value, eager_grad = navigation_value_and_gradient(jnp.array(p), CENTERS, RADIUS)
        jit_value, jit_grad = jitted(jnp.array(p))
        np.testing.assert_allclose(jit_value, eager_value, rtol=1e-13)
        np.testing.assert_allclose(jit_grad, eager_grad, rtol=1e-12, atol=1e-12)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match=r"shape \(m, 2\)"):
        navigation_value(jnp.zeros(2), np.zeros(3), RADIUS)
    with pytest.raises(ValueError, match=r"position must have shape \(2,\)"):
        navigation_value(jnp.zeros(3), CENTERS, RADIUS)
