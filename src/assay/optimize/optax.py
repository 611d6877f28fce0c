"""The Optax back-end: Adam steps inside `jax.jit`, box bounds by projection."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from assay.optimize.evaluator import Evaluator

METHODS = ("adam",)


def run_adam(
    evaluator: Evaluator,
    x0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    max_iterations: int,
    learning_rate: float,
    on_iteration: Callable[[np.ndarray], bool],
) -> dict[str, Any]:
    """`max_iterations` Adam steps from `x0`, each projected back onto the box `[lower, upper]`.

    Step `k` evaluates the gradient on the sample set `evaluator` gives for step `k` (fixed, or
    fresh per step). `on_iteration` sees each evaluated design; the design returned is the
    last iterate.
    """
    optimizer = optax.adam(learning_rate)
    low, high = jnp.asarray(lower), jnp.asarray(upper)

    @jax.jit
    def update(x: jax.Array, state: Any, gradient: jax.Array) -> tuple[jax.Array, Any]:
        updates, state = optimizer.update(gradient, state, x)
        return jnp.clip(optax.apply_updates(x, updates), low, high), state

    x = jnp.asarray(x0)
    state = optimizer.init(x)
    stopped = False
    for step in range(max_iterations):
        evaluator.iteration = step
        evaluation = evaluator(np.asarray(x, dtype=np.float64), step)
        if on_iteration(evaluation.design):
            stopped = True
            break
        x, state = update(x, state, jnp.asarray(evaluation.gradient, dtype=x.dtype))
    return {
        "x": np.asarray(x, dtype=np.float64),
        "success": not stopped,
        "message": "stopped by callback" if stopped else f"completed {max_iterations} Adam steps",
        "stopped": stopped,
    }
