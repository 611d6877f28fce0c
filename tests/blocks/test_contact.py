import jax
import jax.numpy as jnp
import numpy as np
import pytest

from assay.blocks import contact
from assay.blocks.rigid import RigidBody


def reference_sdf(point, pose, half, rounding):
    """Independent numpy reference: distance to the rounded square, by cases."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    local = np.array([[c, s], [-s, c]]) @ (np.asarray(point) - np.asarray(pose[:2]))
    inner = half - rounding
    q = np.abs(local) - inner
    if np.all(q <= 0):
        return max(q) - rounding
    return float(np.hypot(max(q[0], 0), max(q[1], 0))) - rounding


@pytest.mark.parametrize("rounding", [0.0, 0.05])
def test_box_signed_distance_matches_numpy(rounding):
    rng = np.random.default_rng(1)
    pose = np.array([0.2, -0.1, 0.7])
    for point in rng.uniform(-1.0, 1.0, size=(200, 2)):
        got = float(
            contact.box_signed_distance(jnp.asarray(point), jnp.asarray(pose), 0.3, rounding)
        )
        assert got == pytest.approx(reference_sdf(point, pose, 0.3, rounding), abs=1e-12)


def test_box_signed_distance_gradient_is_finite_everywhere():
    grad = jax.grad(contact.box_signed_distance)
    for point in [[0.0, 0.0], [0.3, 0.3], [0.3, 0.0], [0.5, 0.5], [0.1, 0.0]]:
        g = grad(jnp.asarray(point), jnp.zeros(3), 0.3, 0.0)
        assert np.all(np.isfinite(g))
    # Outside a face the gradient is the face normal.
    np.testing.assert_allclose(grad(jnp.array([0.5, 0.1]), jnp.zeros(3), 0.3, 0.0), [1.0, 0.0])


def test_rounding_out_of_range():
    with pytest.raises(ValueError, match="rounding"):
        contact.box_signed_distance(jnp.zeros(2), jnp.zeros(3), 0.3, 0.3)


def test_penalty_force_zero_apart_and_repulsive_in_contact():
    assert float(contact.penalty_normal_force(0.01, -5.0, 300.0, 30.0)) == 0.0
    assert float(contact.penalty_normal_force(-0.01, 0.0, 300.0, 30.0)) == pytest.approx(3.0)
    # Approaching adds damping force; separating fast is clipped at zero (never pulls).
    assert float(contact.penalty_normal_force(-0.01, -0.1, 300.0, 30.0)) == pytest.approx(6.0)
    assert float(contact.penalty_normal_force(-0.01, 1.0, 300.0, 30.0)) == 0.0


def test_critical_damping():
    assert float(contact.critical_damping(1.0, 300.0)) == pytest.approx(2 * np.sqrt(300.0))


def test_smoothed_coulomb_continuous_at_slip_speed():
    limit, slip = 2.0, 0.3
    below = float(contact.smoothed_coulomb(slip - 1e-9, limit, slip))
    above = float(contact.smoothed_coulomb(slip + 1e-9, limit, slip))
    assert below == pytest.approx(-limit, abs=1e-7)
    assert above == pytest.approx(-limit, abs=1e-7)
    # Linear below, saturated above, odd.
    assert float(contact.smoothed_coulomb(0.1, limit, slip)) == pytest.approx(-limit / 3)
    assert float(contact.smoothed_coulomb(-5.0, limit, slip)) == pytest.approx(limit)
    vector = contact.smoothed_coulomb(jnp.array([3.0, 4.0]), limit, slip)
    np.testing.assert_allclose(vector, [-1.2, -1.6])
    assert np.all(
        np.isfinite(jax.grad(lambda v: contact.smoothed_coulomb(v, 1.0, slip).sum())(jnp.zeros(2)))
    )
    with pytest.raises(ValueError, match="slip_speed"):
        contact.smoothed_coulomb(1.0, 1.0, 0.0)


def test_ground_friction_on_the_box():
    box = RigidBody(jnp.zeros(3), jnp.array([0.0, 1.0, -0.1]))
    force, torque = contact.ground_friction(box, 9.81, 0.5, 0.3)
    np.testing.assert_allclose(force, [0.0, -0.5 * 9.81])
    assert float(torque) == pytest.approx(0.1 * 0.5 * 9.81 * (0.1 / 0.3))


def disc(x, y, vx=0.0, vy=0.0):
    return RigidBody(jnp.array([x, y, 0.0]), jnp.array([vx, vy, 0.0]))


BOX = RigidBody(jnp.zeros(3), jnp.zeros(3))


def test_disc_box_contact_apart_is_zero():
    on_disc, on_box = contact.disc_box_contact(
        disc(0.5, 0.0, -1.0), 0.08, BOX, 0.3, 0.01, 300.0, 35.0, 0.2, 0.3
    )
    np.testing.assert_array_equal(on_disc, 0.0)
    np.testing.assert_array_equal(on_box, 0.0)


def test_disc_box_contact_penetrating_pushes_apart_with_friction():
    # Disc overlapping the +x face by 1 cm, sliding along +y.
    on_disc, on_box = contact.disc_box_contact(
        disc(0.37, 0.0, 0.0, 1.0), 0.08, BOX, 0.3, 0.01, 300.0, 0.0, 0.2, 0.3
    )
    assert float(on_disc[0]) == pytest.approx(3.0)  # k · depth, along +x (away from the box)
    assert float(on_disc[1]) == pytest.approx(-0.2 * 3.0)  # full sliding friction opposes +y
    np.testing.assert_allclose(on_box[:2], -on_disc[:2])
    # Friction at the rim spins the disc and the box; about the box centre, r = (0.29, 0).
    assert float(on_box[2]) == pytest.approx(0.29 * 0.6)
