"""Small planner networks: `equinox.nn.MLP`s stored in a design as a dict of float arrays.

A `DesignProblem` design must be a pytree of float arrays, so a network lives in a design as
its parameters only (`mlp_parameters`: "layer{i}_weight", "layer{i}_bias") and is rebuilt
inside the simulator with `mlp_from_parameters`, which needs no random key (the skeleton is
built with `equinox.filter_eval_shape`). `mlp_apply` evaluates the network and can reproduce the
bug of adding each hidden layer's bias after its activation.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

__all__ = [
    "count_parameters",
    "init_mlp",
    "mlp_apply",
    "mlp_from_parameters",
    "mlp_parameters",
]


def _check_sizes(sizes: tuple[int, ...]) -> tuple[int, int, int]:
    checked = tuple(int(s) for s in sizes)
    if len(checked) != 3 or min(checked) < 1:
        raise ValueError(
            f"sizes must be (inputs, hidden width, outputs) of positive integers, got {sizes}"
        )
    return checked[0], checked[1], checked[2]


def _skeleton(sizes: tuple[int, int, int], activation: Callable[[Array], Array]) -> eqx.nn.MLP:
    inputs, width, outputs = sizes
    return eqx.filter_eval_shape(
        lambda: eqx.nn.MLP(
            inputs, outputs, width, depth=1, activation=activation, key=jax.random.key(0)
        )
    )


def init_mlp(
    key: PRNGKeyArray,
    sizes: tuple[int, int, int] = (9, 32, 4),
    scale: float = 0.1,
    activation: Callable[[Array], Array] = jnp.tanh,
) -> eqx.nn.MLP:
    """A one-hidden-layer MLP with every weight and bias drawn as `scale`·N(0, 1) from `key`.

    Example:
        >>> mlp = init_mlp(jax.random.key(0))
        >>> mlp(jnp.zeros(9)).shape, count_parameters(mlp)
        ((4,), 452)
    """
    sizes = _check_sizes(sizes)
    skeleton = _skeleton(sizes, activation)
    params, static = eqx.partition(skeleton, _is_shape)
    shapes, treedef = jax.tree_util.tree_flatten(params)
    keys = jax.random.split(key, len(shapes))
    dtype = jnp.result_type(float)
    values = [
        scale * jax.random.normal(k, s.shape, dtype) for k, s in zip(keys, shapes, strict=True)
    ]
    params = jax.tree_util.tree_unflatten(treedef, values)
    return eqx.combine(params, static)


def _is_shape(x: object) -> bool:
    return isinstance(x, jax.ShapeDtypeStruct) or eqx.is_inexact_array(x)


def mlp_parameters(mlp: eqx.nn.MLP) -> dict[str, Float[Array, "..."]]:
    """The MLP's weights and biases as a flat dict {"layer0_weight": ..., "layer0_bias": ...}.

    Example:
        >>> sorted(mlp_parameters(init_mlp(jax.random.key(0))))
        ['layer0_bias', 'layer0_weight', 'layer1_bias', 'layer1_weight']
    """
    result = {}
    for i, layer in enumerate(mlp.layers):
        if layer.bias is None:
            raise ValueError(f"layer {i} of the MLP has no bias; expected biased linear layers")
        result[f"layer{i}_weight"] = layer.weight
        result[f"layer{i}_bias"] = layer.bias
    return result


def mlp_from_parameters(
    parameters: dict[str, Float[Array, "..."]],
    activation: Callable[[Array], Array] = jnp.tanh,
) -> eqx.nn.MLP:
    """Rebuild a one-hidden-layer MLP from `mlp_parameters` output (sizes read from shapes).

    Example:
        >>> mlp = init_mlp(jax.random.key(0))
        >>> again = mlp_from_parameters(mlp_parameters(mlp))
        >>> bool(jnp.allclose(again(jnp.ones(9)), mlp(jnp.ones(9))))
        True
    """
    expected = ["layer0_bias", "layer0_weight", "layer1_bias", "layer1_weight"]
    if sorted(parameters) != expected:
        raise ValueError(f"parameters must have the keys {expected}, got {sorted(parameters)}")
    hidden = jnp.shape(parameters["layer0_weight"])
    out = jnp.shape(parameters["layer1_weight"])
    if len(hidden) != 2 or len(out) != 2 or out[1] != hidden[0]:
        raise ValueError(
            f"weights of shapes {hidden} and {out} do not form a (inputs, width, outputs) MLP"
        )
    skeleton = _skeleton((hidden[1], hidden[0], out[0]), activation)
    return eqx.tree_at(
        lambda m: (m.layers[0].weight, m.layers[0].bias, m.layers[1].weight, m.layers[1].bias),
        skeleton,
        (
            parameters["layer0_weight"],
            parameters["layer0_bias"],
            parameters["layer1_weight"],
            parameters["layer1_bias"],
        ),
    )


def mlp_apply(
    mlp: eqx.nn.MLP, x: Float[Array, " n"], bias_after_activation: bool = False
) -> Float[Array, " m"]:
    """Evaluate the MLP at x; optionally add each hidden bias after the activation.

    With `bias_after_activation=False` this equals `mlp(x)`. With True, each hidden layer
    computes σ(W x) + b instead of σ(W x + b) (a defect of the paper authors' planner).

    Example:
        >>> mlp = init_mlp(jax.random.key(0))
        >>> bool(jnp.allclose(mlp_apply(mlp, jnp.ones(9)), mlp(jnp.ones(9))))
        True
    """
    *hidden, last = mlp.layers
    for layer in hidden:
        bias = _bias(layer)
        if bias_after_activation:
            x = mlp.activation(layer.weight @ x) + bias
        else:
            x = mlp.activation(layer.weight @ x + bias)
    return last.weight @ x + _bias(last)


def _bias(layer: eqx.nn.Linear) -> Array:
    if layer.bias is None:
        raise ValueError("every layer of the MLP must have a bias (use_bias=True)")
    return layer.bias


def count_parameters(tree: object) -> int:
    """The number of scalars in the float arrays of a pytree (a network or a design).

    Example:
        >>> count_parameters({"a": jnp.zeros((2, 3)), "b": jnp.zeros(4)})
        10
    """
    leaves = jax.tree_util.tree_leaves(eqx.filter(tree, eqx.is_inexact_array))
    return int(sum(leaf.size for leaf in leaves))
