import jax
import jax.numpy as jnp
import numpy as np
import pytest

from assay.blocks.control import gradient_controller


def reference(heading, g, k_p, v_scale):
    n = np.linalg.norm(g)
    n = 1.0 if n < 1e-2 else n
    h = np.array([np.cos(heading), np.sin(heading)])
    omega = k_p * (h[0] * -g[1] - h[1] * -g[0]) / n
    v = min(v_scale * max(h @ -g / n, 0.0), 1.0)
    return np.array([v, omega])


@pytest.mark.parametrize(
    ("heading", "g", "k_p", "v_scale"),
    [
        (0.0, (3.0, -1.0), 0.5, 0.1),
        (2.0, (-0.3, 0.8), 2.5, 0.09),
        (0.5, (-4.0, -4.0), 1.0, 5.0),  # speed saturates at 1
        (1.0, (0.002, -0.004), 1.0, 1.0),  # |g| < 1e-2: not normalized
        (np.pi, (-1.0, 0.0), 1.0, 1.0),  # facing uphill: v = 0
    ],
)
def test_matches_reference(heading, g, k_p, v_scale):
    got = gradient_controller(heading, jnp.array(g), k_p, v_scale)
    np.testing.assert_allclose(got, reference(heading, np.array(g), k_p, v_scale), atol=1e-14)


def test_derivatives_finite_at_zero_gradient():
    jac = jax.jacfwd(lambda g: gradient_controller(0.3, g, 1.0, 0.5))(jnp.zeros(2))
    assert np.all(np.isfinite(jac))
    jac = jax.jacrev(lambda g: gradient_controller(0.3, g, 1.0, 0.5))(jnp.zeros(2))
    assert np.all(np.isfinite(jac))


def test_bad_gradient_shape_raises():
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        gradient_controller(0.0, jnp.zeros(3), 1.0, 1.0)
