import jax
import jax.numpy as jnp
import numpy as np
import pytest

from assay.blocks.dynamics import dubins_jacobian, dubins_step


def test_midpoint_heading_step_matches_closed_form():
    state = jnp.array([1.0, -2.0, 0.3])
    v, omega, dt = 0.7, -0.4, 0.5
    got = dubins_step(state, jnp.array([v, omega]), dt)
    mid = 0.3 + dt * omega / 2
    expected = [1.0 + dt * v * np.cos(mid), -2.0 + dt * v * np.sin(mid), 0.3 + dt * omega]
    np.testing.assert_allclose(got, expected, rtol=1e-14)


def test_noise_is_additive():
    state, u = jnp.array([0.0, 0.0, 1.0]), jnp.array([1.0, 0.5])
    noise = jnp.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(
        dubins_step(state, u, 0.5, noise), dubins_step(state, u, 0.5) + noise, rtol=1e-14
    )


def test_straight_line_in_the_heading_direction():
    got = dubins_step(jnp.array([0.0, 0.0, np.pi / 2]), jnp.array([2.0, 0.0]), 0.25)
    np.testing.assert_allclose(got, [0.0, 0.5, np.pi / 2], atol=1e-15)


@pytest.mark.parametrize("u", [(0.3, 0.0), (1.0, 2.0), (-0.5, -1.0)])
def test_jacobian_matches_jacfwd(u):
    state = jnp.array([0.2, 0.1, -2.5])
    control = jnp.array(u)
    expected = jax.jacfwd(lambda q: dubins_step(q, control, 0.5))(state)
    np.testing.assert_allclose(dubins_jacobian(state, control, 0.5), expected, rtol=1e-13)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="dt must be a positive"):
        dubins_step(jnp.zeros(3), jnp.zeros(2), 0.0)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        dubins_step(jnp.zeros(2), jnp.zeros(2), 0.5)
