import jax
import jax.numpy as jnp
import numpy as np
import pytest

from assay.blocks import ekf


def linear_kalman(mean, cov, F, B, Q, H, R, controls, measurements):
    """The textbook linear Kalman filter in numpy (short-form covariance update)."""
    means, covs = [], []
    for u, z in zip(controls, measurements, strict=True):
        mean, cov = F @ mean + B @ u, F @ cov @ F.T + Q
        S = H @ cov @ H.T + R
        K = cov @ H.T @ np.linalg.inv(S)
        mean, cov = mean + K @ (z - H @ mean), (np.eye(len(mean)) - K @ H) @ cov
        means.append(mean)
        covs.append(cov)
    return np.array(means), np.array(covs)


@pytest.mark.parametrize("k", [1, 2, 3, 5])
def test_linear_model_matches_kalman_closed_form(k):
    rng = np.random.default_rng(k)
    n = 3
    F = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    B = rng.normal(size=(n, 2))
    H = rng.normal(size=(k, n))
    Q = 0.05 * np.eye(n)
    A = rng.normal(size=(k, k))
    R = A @ A.T + 0.1 * np.eye(k)
    controls = rng.normal(size=(20, 2))
    measurements = rng.normal(size=(20, k))
    mean0, cov0 = rng.normal(size=n), np.eye(n)
    expected_means, expected_covs = linear_kalman(
        mean0, cov0, F, B, Q, H, R, controls, measurements
    )

    state = ekf.init(jnp.array(mean0), jnp.array(cov0))
    for t in range(20):
        state = ekf.predict(state, lambda x, u: F @ x + B @ u, controls[t], Q)
        state = ekf.update(state, lambda x: H @ x, measurements[t], R)
        np.testing.assert_allclose(state.mean, expected_means[t], rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(state.cov, expected_covs[t], rtol=1e-9, atol=1e-11)


def test_analytic_jacobians_match_jacfwd():
    def f(x, u):
        return jnp.stack([x[0] + u[0] * jnp.cos(x[2]), x[1] + u[0] * jnp.sin(x[2]), x[2] + u[1]])

    def h(x):
        return jnp.stack([x[2], x[0] ** 2 + x[1] ** 2])

    state = ekf.init(jnp.array([0.3, -0.2, 0.5]), 0.1 * jnp.eye(3))
    u, z = jnp.array([0.5, 0.1]), jnp.array([0.55, 0.2])
    auto = ekf.update(ekf.predict(state, f, u, 0.01 * jnp.eye(3)), h, z, 0.1 * jnp.eye(2))
    given = ekf.update(
        ekf.predict(state, f, u, 0.01 * jnp.eye(3), jacobian=jax.jacfwd(f)),
        h,
        z,
        0.1 * jnp.eye(2),
        jacobian=jax.jacfwd(h),
    )
    np.testing.assert_allclose(auto.mean, given.mean, rtol=1e-14)
    np.testing.assert_allclose(auto.cov, given.cov, rtol=1e-14)


def test_covariance_stays_symmetric_positive_definite():
    # Very precise measurements of an ill-conditioned state: the short form loses definiteness.
    rng = np.random.default_rng(1)
    state = ekf.init(jnp.zeros(3), jnp.diag(jnp.array([1e6, 1.0, 1e-6])))
    H = jnp.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0], [1.0, 0.0, 1e-3]])
    R = 1e-10 * jnp.eye(3)
    for _ in range(200):
        state = ekf.predict(state, lambda x, u: x + u, jnp.zeros(3), 1e-12 * jnp.eye(3))
        state = ekf.update(state, lambda x: H @ x, rng.normal(size=3), R)
        np.testing.assert_array_equal(state.cov, state.cov.T)
        assert np.linalg.eigvalsh(np.asarray(state.cov)).min() > 0


def test_wrap_angle_range():
    angles = jnp.array([-np.pi, np.pi, 3 * np.pi, -3 * np.pi + 1e-9, 0.1, 7.0, -7.0])
    wrapped = np.asarray(ekf.wrap_angle(angles))
    assert np.all(wrapped > -np.pi) and np.all(wrapped <= np.pi)
    np.testing.assert_allclose(np.cos(wrapped), np.cos(angles), atol=1e-12)
    np.testing.assert_allclose(wrapped[:2], [np.pi, np.pi])


def test_angle_mask_wraps_the_heading_residual():
    state = ekf.init(jnp.array([np.pi - 0.05]), jnp.eye(1))
    z = jnp.array([-np.pi + 0.05])  # 0.1 rad ahead, across the cut
    wrapped = ekf.update(state, lambda x: x, z, jnp.eye(1), angle_mask=jnp.array([True]))
    raw = ekf.update(state, lambda x: x, z, jnp.eye(1))
    np.testing.assert_allclose(wrapped.mean, [np.pi - 0.05 + 0.05], rtol=1e-12)
    np.testing.assert_allclose(raw.mean, [np.pi - 0.05 - (2 * np.pi - 0.1) / 2], rtol=1e-12)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match=r"shape \(n, n\)"):
        ekf.init(jnp.zeros(3), jnp.eye(2))
    state = ekf.init(jnp.zeros(2), jnp.eye(2))
    with pytest.raises(ValueError, match=r"R must have shape \(2, 2\)"):
        ekf.update(state, lambda x: x, jnp.zeros(2), jnp.eye(3))
    with pytest.raises(ValueError, match="angle_mask"):
        ekf.update(state, lambda x: x, jnp.zeros(2), jnp.eye(2), angle_mask=[True])
    with pytest.raises(ValueError, match=r"Q must have shape \(2, 2\)"):
        ekf.predict(state, lambda x, u: x, jnp.zeros(1), jnp.eye(3))


@pytest.mark.parametrize("wrap", [False, True])
def test_independent_components_update_equals_the_joint_update(wrap):
    # A nonlinear measurement (a heading and two squared ranges) with diagonal noise: folding
    # the components in one at a time, linearized at the prior, is the joint update exactly.
    beacons = jnp.array([[-1.0, 0.5], [0.3, -0.8]])

    def h(x):
        ranges = jnp.sum((x[None, :2] - beacons) ** 2, axis=1)
        return jnp.concatenate([x[2:], ranges])

    prior = ekf.init(
        jnp.array([0.2, -0.1, 3.0]),
        jnp.array([[0.3, 0.1, 0.0], [0.1, 0.2, 0.05], [0.0, 0.05, 0.4]]),
    )
    z = jnp.array([-3.1, 1.7, 0.9])
    variances = jnp.array([0.1, 0.01, 0.02])
    mask = jnp.array([True, False, False]) if wrap else None
    joint = ekf.update(prior, h, z, jnp.diag(variances), angle_mask=mask)
    folded = ekf.update_independent(prior, h, z, variances, angle_mask=mask)
    np.testing.assert_allclose(folded.mean, joint.mean, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(folded.cov, joint.cov, rtol=1e-11, atol=1e-13)
    assert np.all(np.linalg.eigvalsh(np.asarray(folded.cov)) > 0)


def test_independent_update_checks_its_shapes():
    prior = ekf.init(jnp.zeros(2), jnp.eye(2))
    with pytest.raises(ValueError, match="same shape"):
        ekf.update_independent(prior, lambda x: x, jnp.ones(2), jnp.ones(3))
