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


def test_smoothed_value_is_exact_away_from_switches_and_close_near_them():
    # The polynomial smooth minimum equals the minimum where clearances differ by more than τ,
    # and lies at most τ/4 below it where they do not: V_τ >= V, with V_τ -> V as τ -> 0.
    far = jnp.array([-0.5, 0.3])
    assert float(navigation_value(far, CENTERS, RADIUS, smoothing=0.01)) == float(
        navigation_value(far, CENTERS, RADIUS)
    )
    centers = jnp.array([[0.0, 0.5], [0.0, -0.5]])
    between = jnp.array([0.3, 0.0])  # equidistant: the two clearances are equal
    exact = float(navigation_value(between, centers, 0.2))
    clearance = 0.3**2 + 0.5**2 - 0.2**2
    for tau in (1e-1, 1e-2, 1e-3):
        smooth = float(navigation_value(between, centers, 0.2, smoothing=tau))
        assert exact <= smooth <= 2 * 0.3**2 + 0.05 / (clearance - tau / 4) + 1e-12


def test_smoothed_gradient_is_continuous_where_the_nearest_obstacle_switches():
    # Two points either side of the bisector of two obstacles: the exact gradient jumps, the
    # smoothed one changes by no more than its Lipschitz constant times the distance.
    centers = jnp.array([[0.0, 0.5], [0.0, -0.5]])
    below, above = jnp.array([0.3, -1e-6]), jnp.array([0.3, 1e-6])
    exact_jump = (
        navigation_value_and_gradient(above, centers, 0.2)[1]
        - (navigation_value_and_gradient(below, centers, 0.2)[1])
    )
    smooth = [
        navigation_value_and_gradient(q, centers, 0.2, smoothing=0.01)[1] for q in (below, above)
    ]
    assert float(jnp.linalg.norm(exact_jump)) > 0.1
    assert float(jnp.linalg.norm(smooth[1] - smooth[0])) < 1e-3
    np.testing.assert_allclose(
        smooth[0], jax.grad(navigation_value)(below, centers, 0.2, smoothing=0.01), rtol=1e-10
    )


def test_negative_smoothing_is_an_error():
    with pytest.raises(ValueError, match="smoothing"):
        navigation_value(jnp.zeros(2), CENTERS, RADIUS, smoothing=-1.0)


@pytest.mark.parametrize("p", POINTS)
def test_smoothed_gradient_in_closed_form_matches_autodiff(p):
    position = jnp.array(p)
    _, gradient = navigation_value_and_gradient(position, CENTERS, RADIUS, smoothing=0.01)
    expected = jax.grad(navigation_value)(position, CENTERS, RADIUS, smoothing=0.01)
    np.testing.assert_allclose(gradient, expected, rtol=1e-10, atol=1e-12)


def test_smoothed_value_depends_only_on_the_two_nearest_obstacles():
    # The blend of the two smallest clearances: obstacles beyond the second-nearest change
    # nothing, in any order, and the second-nearest does.
    position = jnp.array([-1.3, 0.05])
    order = np.argsort(np.sum((np.asarray(CENTERS) - np.asarray(position)) ** 2, axis=1))
    two = CENTERS[order[:2]]
    expected = navigation_value_and_gradient(position, two, RADIUS, smoothing=0.5)
    for centers in (CENTERS, CENTERS[order[::-1]]):
        got = navigation_value_and_gradient(position, centers, RADIUS, smoothing=0.5)
        np.testing.assert_allclose(got[0], expected[0], rtol=1e-14)
        np.testing.assert_allclose(got[1], expected[1], rtol=1e-14)
    nearest_only = navigation_value(position, CENTERS[order[:1]], RADIUS, smoothing=0.5)
    assert float(nearest_only) != float(expected[0])


def test_smoothed_function_with_one_obstacle_is_the_smoothly_clipped_barrier():
    centers = jnp.array([[0.0, 0.5]])
    position = jnp.array([0.2, 0.1])
    value, gradient = navigation_value_and_gradient(position, centers, 0.2, smoothing=0.01)
    assert float(value) == pytest.approx(float(navigation_value(position, centers, 0.2)))
    np.testing.assert_allclose(
        gradient, jax.grad(navigation_value)(position, centers, 0.2, smoothing=0.01), rtol=1e-12
    )


def test_selected_obstacles_can_be_saved_instead_of_recomputed():
    from assay.blocks.navigation import SELECTED_OBSTACLES, navigation_value_and_gradient

    centers = np.array([[-1.0, 0.5], [-0.5, -0.2], [0.3, 0.4]])

    def total(position, smoothing):
        value, gradient = navigation_value_and_gradient(position, centers, 0.2, smoothing=smoothing)
        return value + gradient[0]

    policy = jax.checkpoint_policies.save_only_these_names(SELECTED_OBSTACLES)
    position = jnp.array([-0.8, 0.1])
    for smoothing in (0.0, 0.01):
        saved = jax.checkpoint(lambda p, s=smoothing: total(p, s), policy=policy)
        assert SELECTED_OBSTACLES in str(jax.make_jaxpr(jax.grad(saved))(position))
        np.testing.assert_allclose(
            jax.grad(saved)(position),
            jax.grad(lambda p, s=smoothing: total(p, s))(position),
            rtol=1e-14,
        )
