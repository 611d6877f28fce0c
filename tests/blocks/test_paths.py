import jax
import jax.numpy as jnp
import numpy as np
import pytest

from assay.blocks import paths
from assay.blocks.rigid import RigidBody

POINTS = jnp.array([[0.0, 0.0], [1.0, 2.0], [3.0, -1.0], [4.0, 0.5]])


def test_bezier_endpoints_and_derivative():
    np.testing.assert_allclose(paths.bezier(POINTS, 0.0), POINTS[0])
    np.testing.assert_allclose(paths.bezier(POINTS, 1.0), POINTS[-1])
    # End tangents are n (P1 - P0) and n (Pn - Pn-1).
    np.testing.assert_allclose(paths.bezier_velocity(POINTS, 0.0), 3 * (POINTS[1] - POINTS[0]))
    np.testing.assert_allclose(paths.bezier_velocity(POINTS, 1.0), 3 * (POINTS[3] - POINTS[2]))
    for s in [0.2, 0.5, 0.9]:
        np.testing.assert_allclose(
            paths.bezier_velocity(POINTS, s),
            jax.jacfwd(lambda u: paths.bezier(POINTS, u))(s),
            rtol=1e-12,
        )


def test_quadratic_path_endpoints_and_straight_line():
    start, end = jnp.array([0.1, -0.4]), jnp.array([0.5, 0.3])
    points = paths.quadratic_path(start, end, jnp.zeros(2))
    np.testing.assert_allclose(paths.bezier(points, 0.0), start)
    np.testing.assert_allclose(paths.bezier(points, 1.0), end)
    np.testing.assert_allclose(paths.bezier(points, 0.25), start + 0.25 * (end - start))
    with pytest.raises(ValueError, match="shape"):
        paths.quadratic_path(jnp.zeros(3), end, jnp.zeros(2))
    with pytest.raises(ValueError, match="control points"):
        paths.bezier(jnp.zeros((1, 2)), 0.5)


def test_tracking_command_turns_toward_and_drives_to_the_reference():
    pose = jnp.array([0.0, 0.0, 0.0])
    v, w = paths.tracking_command(pose, jnp.array([0.1, 0.0]), jnp.zeros(2), 5.0, 3.0)
    assert float(v) == pytest.approx(0.5) and float(w) == pytest.approx(0.0)
    _, left = paths.tracking_command(pose, jnp.array([0.0, 0.1]), jnp.zeros(2), 5.0, 3.0)
    _, right = paths.tracking_command(pose, jnp.array([0.0, -0.1]), jnp.zeros(2), 5.0, 3.0)
    assert float(left) == pytest.approx(3.0) and float(right) == pytest.approx(-3.0)
    # At rest on the reference: no command, and a finite gradient.
    at_rest = paths.tracking_command(pose, jnp.zeros(2), jnp.zeros(2), 5.0, 3.0)
    np.testing.assert_array_equal(at_rest, 0.0)
    g = jax.jacfwd(lambda r: paths.tracking_command(pose, r, jnp.zeros(2), 5.0, 3.0))(jnp.zeros(2))
    assert np.all(np.isfinite(g))


def test_velocity_tracking_respects_the_friction_limit():
    robot = RigidBody(jnp.array([0.0, 0.0, jnp.pi / 2]), jnp.zeros(3))
    limit = 0.7 * 2.7 * 9.81
    wrench = paths.velocity_tracking(robot, jnp.array([5.0, 0.0]), 2.7, 0.08, 0.7, 0.3)
    np.testing.assert_allclose(wrench[:2], [0.0, limit], atol=1e-12)
    # Small errors are tracked linearly, with gain μ m g / ψ_s.
    small = paths.velocity_tracking(robot, jnp.array([0.03, 0.0]), 2.7, 0.08, 0.7, 0.3)
    assert float(small[1]) == pytest.approx(limit * 0.03 / 0.3)
    # A sideways slip is resisted.
    sliding = RigidBody(robot.pose, jnp.array([0.1, 0.0, 0.0]))
    assert float(paths.velocity_tracking(sliding, jnp.zeros(2), 2.7, 0.08, 0.7, 0.3)[0]) < 0
    spin = paths.velocity_tracking(robot, jnp.array([0.0, 100.0]), 2.7, 0.08, 0.7, 0.3)
    assert float(spin[2]) == pytest.approx(limit * 0.08)
