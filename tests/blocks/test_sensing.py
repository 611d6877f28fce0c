import jax
import jax.numpy as jnp
import numpy as np
import pytest

from assay.blocks.sensing import (
    compass,
    compass_jacobian,
    compose,
    squared_range_jacobian,
    squared_ranges,
)

BEACONS = jnp.array([[-2.0, 0.0], [0.5, 1.5]])
STATE = jnp.array([-1.0, 0.25, 0.7])


def test_squared_ranges_match_numpy():
    expected = np.sum((np.asarray(STATE[:2]) - np.asarray(BEACONS)) ** 2, axis=1)
    np.testing.assert_allclose(squared_ranges(STATE, BEACONS), expected, rtol=1e-14)


def test_jacobians_match_jacfwd():
    np.testing.assert_allclose(
        squared_range_jacobian(STATE, BEACONS),
        jax.jacfwd(lambda q: squared_ranges(q, BEACONS))(STATE),
        rtol=1e-14,
    )
    np.testing.assert_allclose(compass_jacobian(STATE), jax.jacfwd(compass)(STATE))


def test_compose_concatenates_in_order():
    h = compose(compass, lambda q: squared_ranges(q, BEACONS))
    expected = np.concatenate([[0.7], np.asarray(squared_ranges(STATE, BEACONS))])
    np.testing.assert_allclose(h(STATE), expected, rtol=1e-14)
    assert jax.jacfwd(h)(STATE).shape == (3, 3)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match=r"shape \(m, 2\)"):
        squared_ranges(STATE, jnp.zeros(2))
    with pytest.raises(ValueError, match="at least one sensor"):
        compose()
    with pytest.raises(ValueError, match="compass index 5"):
        compass(STATE, index=5)
