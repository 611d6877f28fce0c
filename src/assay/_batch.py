"""A batch of simulations, apart from the problem that runs it: the key it is drawn with
(`check_key`), the independent draws of its exogenous parameters (`independent_draws`) and the
variance-regularized objective of its costs (`variance_regularized`, the paper's eq. 2).

`assay.problem` re-exports all three; `DesignProblem` draws and scores its batches with them.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist

from assay._types import Exogenous, Key

__all__ = ["check_key", "independent_draws", "variance_regularized"]


def independent_draws(
    exogenous: Mapping[str, dist.Distribution], key: Key, n: int, skip: Collection[str] = ()
) -> Exogenous:
    """`n` independent draws of every name, the i-th name in sorted order from `fold_in(key, i)`.

    This is how `DesignProblem.sample_exogenous` draws without a `sampler` (skipping the frozen
    names, which keeps the others' draws as they were); a sampler that makes some names
    dependent can start from it, so that the other names keep their draws.

    Example:
        >>> import numpyro.distributions as dist
        >>> independent_draws({"a": dist.Normal(0.0, 1.0)}, jax.random.key(0), 3)["a"].shape
        (3,)
    """
    draws = {}
    for index, name in enumerate(sorted(exogenous)):
        if name in skip:
            continue
        # numpyro broadcasts parameters against the sample shape by rank promotion; allow it
        # here so that strict user settings do not reject ordinary draws.
        with jax.numpy_rank_promotion("allow"):
            draws[name] = exogenous[name].sample(jax.random.fold_in(key, index), (n,))
    return draws


def variance_regularized(
    costs: jax.Array, variance_weight: float
) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
    """The objective of a batch of costs, the paper's eq. 2: `(objective, (mean, variance))`.

    objective = mean_i J_i + variance_weight * sum_i (J_i - mean)^2 / (N - 1); the variance of a
    single cost is 0. `DesignProblem.objective` and the optimizer's gradients
    (`assay.objective`) both take it from here.

    Example:
        >>> value, (mean, variance) = variance_regularized(jnp.array([1.0, 3.0]), 0.5)
        >>> float(mean), float(variance), float(value)
        (2.0, 2.0, 3.0)
    """
    mean = jnp.mean(costs)
    if costs.shape[0] > 1:
        variance = jnp.sum((costs - mean) ** 2) / (costs.shape[0] - 1)
    else:
        variance = jnp.zeros_like(mean)
    return mean + variance_weight * variance, (mean, variance)


def check_key(key: Any) -> jax.Array:
    """`key` as one typed JAX random key, or a `ValueError` that says how to make one.

    A raw `uint32[2]` key (`jax.random.PRNGKey(seed)`) is wrapped into a typed key with the same
    random stream. An integer seed is refused with the call that makes a key of it: assay takes
    keys, never seeds, so that every random stream is visible in the code that starts it.

    Example:
        >>> check_key(jax.random.key(0)).shape
        ()
        >>> check_key(0)
        Traceback (most recent call last):
            ...
        ValueError: key must be a JAX random key, got the integer 0: pass jax.random.key(0)
    """
    if key is None:
        raise ValueError("key is required: pass jax.random.key(seed); assay never defaults a key")
    if isinstance(key, int | np.integer) and not isinstance(key, bool):
        raise ValueError(
            f"key must be a JAX random key, got the integer {int(key)}: pass "
            f"jax.random.key({int(key)})"
        )
    array = key if isinstance(key, jax.Array) else jnp.asarray(key)
    if not jnp.issubdtype(array.dtype, jax.dtypes.prng_key):
        if array.dtype != jnp.uint32 or array.shape != (2,):
            hint = "jax.random.key(seed)"
            if jnp.issubdtype(array.dtype, jnp.integer) and array.shape == ():
                hint = f"jax.random.key({int(array)})"
            raise ValueError(
                f"key must be a single JAX random key ({hint}), got an array of dtype "
                f"{array.dtype} and shape {array.shape}"
            )
        array = jax.random.wrap_key_data(array)
    if array.shape != ():
        raise ValueError(
            f"key must be a single key, got a key array of shape {array.shape}; "
            "pick one (keys[0]) or fold an index in (jax.random.fold_in(key, i))"
        )
    return array
