import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from assay.blocks import networks


def test_mlp_has_452_parameters_and_scaled_weights():
    mlp = networks.init_mlp(jax.random.key(0))
    assert isinstance(mlp, eqx.nn.MLP)
    assert networks.count_parameters(mlp) == 452
    params = networks.mlp_parameters(mlp)
    assert {k: v.shape for k, v in params.items()} == {
        "layer0_weight": (32, 9),
        "layer0_bias": (32,),
        "layer1_weight": (4, 32),
        "layer1_bias": (4,),
    }
    flat = np.concatenate([np.ravel(v) for v in params.values()])
    # 452 draws of 0.1 N(0, 1): the sample std is within 10% of 0.1 with overwhelming probability.
    assert 0.09 < flat.std() < 0.11
    assert all(v.dtype == jnp.float64 for v in params.values())


def test_init_is_deterministic_in_the_key():
    a = networks.mlp_parameters(networks.init_mlp(jax.random.key(0)))
    b = networks.mlp_parameters(networks.init_mlp(jax.random.key(0)))
    c = networks.mlp_parameters(networks.init_mlp(jax.random.key(1)))
    np.testing.assert_array_equal(a["layer0_weight"], b["layer0_weight"])
    assert not np.allclose(a["layer0_weight"], c["layer0_weight"])


def test_round_trip_and_bias_flag():
    mlp = networks.init_mlp(jax.random.key(0))
    x = jnp.linspace(-1.0, 1.0, 9)
    again = networks.mlp_from_parameters(networks.mlp_parameters(mlp))
    np.testing.assert_allclose(again(x), mlp(x), rtol=1e-14)
    np.testing.assert_allclose(networks.mlp_apply(mlp, x), mlp(x), rtol=1e-14)
    layer0, layer1 = mlp.layers
    late = layer1.weight @ (jnp.tanh(layer0.weight @ x) + layer0.bias) + layer1.bias
    np.testing.assert_allclose(networks.mlp_apply(mlp, x, bias_after_activation=True), late)
    assert not np.allclose(late, mlp(x))


def test_bad_parameters():
    with pytest.raises(ValueError, match="keys"):
        networks.mlp_from_parameters({"w": jnp.zeros(3)})
    params = networks.mlp_parameters(networks.init_mlp(jax.random.key(0)))
    params["layer1_weight"] = jnp.zeros((4, 5))
    with pytest.raises(ValueError, match="do not form"):
        networks.mlp_from_parameters(params)
    with pytest.raises(ValueError, match="sizes"):
        networks.init_mlp(jax.random.key(0), (9, 0, 4))
