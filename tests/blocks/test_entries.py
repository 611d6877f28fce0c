"""The tuple-of-entries form: helpers, and every block giving the same numbers in both forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from assay.blocks import contact, control, dynamics, ekf, entries, navigation, paths, rigid, sensing

STATE = jnp.array([-1.0, 0.25, 0.7])
BEACONS = jnp.array([[-2.0, 0.0], [0.5, 1.5]])
OBSTACLES = np.array([[-1.0, 0.5], [-0.5, -0.2], [0.3, 0.4]])


def as_entries(value):
    value = jnp.asarray(value)
    if value.ndim == 1:
        return tuple(value[i] for i in range(value.shape[0]))
    return tuple(tuple(value[i, j] for j in range(value.shape[1])) for i in range(value.shape[0]))


def assert_same(from_entries, from_array):
    assert entries.is_entries(from_entries)
    np.testing.assert_allclose(np.asarray(from_entries), from_array, rtol=1e-15, atol=1e-15)


def test_vector_and_matrix_accept_arrays_numpy_and_tuples():
    for value in (STATE, np.asarray(STATE), as_entries(STATE)):
        assert [float(e) for e in entries.vector(value, 3, "state")] == [-1.0, 0.25, 0.7]
    matrix = entries.matrix(np.eye(2), 2, 2, "M", jnp.float32)
    assert matrix[0][0].dtype == jnp.float32 and float(matrix[0][1]) == 0.0
    assert entries.length(as_entries(STATE), "state") == 3


def test_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match=r"state must have shape \(3,\), got \(2,\)"):
        entries.vector(jnp.zeros(2), 3, "state")
    with pytest.raises(ValueError, match="state must have 3 entries, got 2"):
        entries.vector((1.0, 2.0), 3, "state")
    with pytest.raises(ValueError, match="M must have 2 rows of 2 entries"):
        entries.matrix(((1.0,), (2.0,)), 2, 2, "M")
    with pytest.raises(ValueError, match="must be a vector"):
        entries.length(jnp.zeros((2, 2)), "state")


def test_pack_and_concatenate_keep_the_form():
    parts = [jnp.array(1.0), jnp.array(2.0)]
    assert isinstance(entries.pack((), parts), tuple)
    assert entries.pack(jnp.zeros(2), parts).shape == (2,)
    assert len(entries.concatenate([(parts[0],), tuple(parts)])) == 3
    assert entries.concatenate([jnp.zeros(1), jnp.ones(2)]).shape == (3,)


def test_dynamics_in_both_forms():
    u, noise = jnp.array([0.7, -0.4]), jnp.array([0.01, -0.02, 0.03])
    assert_same(
        dynamics.dubins_step(as_entries(STATE), as_entries(u), 0.5, as_entries(noise)),
        dynamics.dubins_step(STATE, u, 0.5, noise),
    )
    assert_same(
        dynamics.dubins_jacobian(as_entries(STATE), as_entries(u), 0.5),
        dynamics.dubins_jacobian(STATE, u, 0.5),
    )


def test_controller_in_both_forms():
    gradient = jnp.array([-1.0, 0.4])
    assert_same(
        control.gradient_controller(0.3, as_entries(gradient), 2.0, 0.5),
        control.gradient_controller(0.3, gradient, 2.0, 0.5),
    )


def test_sensors_in_both_forms():
    state = as_entries(STATE)
    beacon_pairs = as_entries(BEACONS)
    assert_same(sensing.squared_ranges(state, beacon_pairs), sensing.squared_ranges(STATE, BEACONS))
    assert_same(
        sensing.squared_range_jacobian(state, BEACONS),
        sensing.squared_range_jacobian(STATE, BEACONS),
    )
    assert_same(sensing.compass(state), sensing.compass(STATE))
    assert_same(sensing.compass_jacobian(state), sensing.compass_jacobian(STATE))
    h = sensing.compose(sensing.compass, lambda q: sensing.squared_ranges(q, BEACONS))
    assert_same(h(state), h(STATE))


@pytest.mark.parametrize("smoothing", [0.0, 0.01])
def test_navigation_in_both_forms(smoothing):
    position = jnp.array([-0.8, 0.1])
    value, gradient = navigation.navigation_value_and_gradient(
        as_entries(position), OBSTACLES, 0.2, smoothing=smoothing
    )
    expected_value, expected_gradient = navigation.navigation_value_and_gradient(
        position, OBSTACLES, 0.2, smoothing=smoothing
    )
    assert float(value) == pytest.approx(float(expected_value), rel=1e-15)
    assert_same(gradient, expected_gradient)


def test_navigation_with_traced_centers_matches_constant_centers():
    position = jnp.array([-0.8, 0.1])

    def value(centers):
        return navigation.navigation_value(position, centers, 0.2, smoothing=0.01)

    assert float(jax.jit(value)(jnp.asarray(OBSTACLES))) == pytest.approx(
        float(value(OBSTACLES)), rel=1e-15
    )


def test_filter_in_both_forms():
    mean, cov = (
        jnp.array([0.1, -0.2, 0.3]),
        jnp.array([[0.5, 0.1, 0.0], [0.1, 0.4, 0.05], [0.0, 0.05, 0.3]]),
    )
    Q = 0.01 * np.eye(3)
    u = jnp.array([0.6, 0.2])

    def f(q, u):
        return dynamics.dubins_step(q, u, 0.5)

    def jac(q, u):
        return dynamics.dubins_jacobian(q, u, 0.5)

    def h(q):
        return sensing.compose(sensing.compass, lambda s: sensing.squared_ranges(s, BEACONS))(q)

    z = jnp.array([3.5, 4.0, 2.0])
    array_state = ekf.init(mean, cov)
    tuple_state = ekf.init(as_entries(mean), as_entries(cov))
    for jacobian in (jac, None):
        predicted = ekf.predict(tuple_state, f, as_entries(u), Q, jacobian=jacobian)
        expected = ekf.predict(array_state, f, u, Q, jacobian=jacobian)
        assert_same(predicted.mean, expected.mean)
        assert_same(predicted.cov, expected.cov)
    mask = np.array([True, False, False])
    for update, noise in (
        (ekf.update_independent, jnp.array([0.1, 0.01, 0.02])),
        (ekf.update, jnp.diag(jnp.array([0.1, 0.01, 0.02]))),
    ):
        got = update(predicted, h, as_entries(z), noise, angle_mask=mask)
        want = update(expected, h, z, noise, angle_mask=mask)
        assert_same(got.mean, want.mean)
        assert_same(got.cov, want.cov)


def body_in_both_forms(pose, velocity):
    body = rigid.RigidBody(jnp.array(pose), jnp.array(velocity))
    return rigid.as_entries(body), body


def test_rigid_bodies_in_both_forms():
    reference = jnp.array([0.3, -0.2, 0.9])
    pose = jnp.array([1.0, 0.5, -0.4])
    tuple_body, array_body = body_in_both_forms(pose, [0.2, -0.1, 0.7])
    assert_same(
        rigid.to_frame(as_entries(reference), as_entries(pose)), rigid.to_frame(reference, pose)
    )
    assert_same(rigid.from_frame(reference, as_entries(pose)), rigid.from_frame(reference, pose))
    assert_same(
        rigid.velocity_to_frame(reference, tuple_body.velocity),
        rigid.velocity_to_frame(reference, array_body.velocity),
    )
    point = jnp.array([0.4, 0.9])
    assert_same(
        rigid.point_velocity(tuple_body, as_entries(point)),
        rigid.point_velocity(array_body, point),
    )
    force = jnp.array([2.0, -1.0])
    stepped = rigid.euler_step(tuple_body, as_entries(force), 0.3, 2.0, 0.5, 0.1)
    expected = rigid.euler_step(array_body, force, 0.3, 2.0, 0.5, 0.1)
    assert_same(stepped.pose, expected.pose)
    assert_same(stepped.velocity, expected.velocity)
    assert_same(rigid.as_entries(rigid.as_arrays(tuple_body)).pose, array_body.pose)


def test_contact_in_both_forms():
    disc_entries, disc = body_in_both_forms([0.36, 0.05, 0.2], [-0.1, 0.6, 1.5])
    box_entries, box = body_in_both_forms([0.02, -0.01, 0.3], [0.1, 0.0, -0.4])
    got = contact.disc_box_contact(
        disc_entries, 0.08, box_entries, 0.3, 0.01, 300.0, 35.0, 0.2, 0.3
    )
    want = contact.disc_box_contact(disc, 0.08, box, 0.3, 0.01, 300.0, 35.0, 0.2, 0.3)
    assert float(jnp.abs(want[0]).max()) > 0.1  # in contact: the comparison is not of zeros
    for g, w in zip(got, want, strict=True):
        assert_same(g, w)
    force, torque = contact.ground_friction(box_entries, 9.81, 0.5, 0.3)
    expected_force, expected_torque = contact.ground_friction(box, 9.81, 0.5, 0.3)
    assert_same(force, expected_force)
    assert float(torque) == pytest.approx(float(expected_torque), rel=1e-15)
    assert_same(
        contact.smoothed_coulomb((jnp.array(0.1), jnp.array(-0.4)), 2.0, 0.3),
        contact.smoothed_coulomb(jnp.array([0.1, -0.4]), 2.0, 0.3),
    )


def test_paths_in_both_forms():
    points = jnp.array([[0.0, 0.0], [1.0, 2.0], [3.0, -1.0]])
    assert_same(paths.bezier(as_entries(points), 0.3), paths.bezier(points, 0.3))
    assert_same(paths.bezier_velocity(as_entries(points), 0.3), paths.bezier_velocity(points, 0.3))
    start, end, offset = jnp.array([0.1, -0.4]), jnp.array([0.5, 0.3]), jnp.array([0.0, 0.2])
    assert_same(
        paths.quadratic_path(as_entries(start), as_entries(end), as_entries(offset)),
        paths.quadratic_path(start, end, offset),
    )
    pose, reference = jnp.array([0.1, 0.2, 0.4]), jnp.array([0.3, 0.1])
    assert_same(
        paths.tracking_command(as_entries(pose), as_entries(reference), (0.1, 0.0), 10.0, 5.0),
        paths.tracking_command(pose, reference, jnp.array([0.1, 0.0]), 10.0, 5.0),
    )
    robot_entries, robot = body_in_both_forms(pose, [0.2, -0.1, 0.7])
    command = jnp.array([0.5, -1.0])
    assert_same(
        paths.velocity_tracking(robot_entries, as_entries(command), 2.7, 0.08, 0.7, 0.3),
        paths.velocity_tracking(robot, command, 2.7, 0.08, 0.7, 0.3),
    )
