import jax.numpy as jnp
import numpy as np
import pytest

from assay.blocks import rigid


def test_inertias():
    assert float(rigid.disc_inertia(2.7, 0.08)) == pytest.approx(0.5 * 2.7 * 0.08**2)
    assert float(rigid.box_inertia(1.0, 0.61)) == pytest.approx(0.61**2 / 6)


def test_euler_step_is_explicit():
    body = rigid.RigidBody(jnp.array([1.0, 2.0, 0.5]), jnp.array([0.1, -0.2, 0.3]))
    new = rigid.euler_step(body, jnp.array([2.0, 4.0]), 1.0, 2.0, 0.5, 0.1)
    # The pose moves with the old velocity, the velocity with the force.
    np.testing.assert_allclose(new.pose, [1.01, 1.98, 0.53])
    np.testing.assert_allclose(new.velocity, [0.2, 0.0, 0.5])


def test_euler_step_rejects_bad_input():
    body = rigid.RigidBody(jnp.zeros(3), jnp.zeros(3))
    with pytest.raises(ValueError, match="dt"):
        rigid.euler_step(body, jnp.zeros(2), 0.0, 1.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="shape"):
        rigid.euler_step(body, jnp.zeros(3), 0.0, 1.0, 1.0, 0.1)


def test_frames_round_trip_and_match_rotation():
    rng = np.random.default_rng(0)
    for _ in range(5):
        reference, pose = jnp.asarray(rng.normal(size=3)), jnp.asarray(rng.normal(size=3))
        local = rigid.to_frame(reference, pose)
        np.testing.assert_allclose(rigid.from_frame(reference, local), pose, atol=1e-12)
        c, s = np.cos(reference[2]), np.sin(reference[2])
        expected = np.array([[c, s], [-s, c]]) @ np.asarray(pose[:2] - reference[:2])
        np.testing.assert_allclose(local[:2], expected, atol=1e-12)


def test_point_velocity_of_a_spinning_body():
    body = rigid.RigidBody(jnp.array([1.0, 1.0, 0.0]), jnp.array([0.5, 0.0, 2.0]))
    # r = (0, 1): ω × r = 2 * (-1, 0).
    np.testing.assert_allclose(rigid.point_velocity(body, jnp.array([1.0, 2.0])), [-1.5, 0.0])
