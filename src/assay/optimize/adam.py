"""Adam through Optax: steps inside `jax.jit`, box bounds by projection, for large designs."""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import optax

from assay.optimize.method import Method, Minimization, is_positive_number
from assay.optimize.result import Outcome, Status


@dataclasses.dataclass(frozen=True)
class Adam(Method):
    """Adam (`method="adam"`): `max_iterations` steps, each projected back onto the box bounds.

    A first-order stochastic method for designs with many parameters (a planner's weights). It
    tests no convergence: a run that takes every step ends `Status.CONVERGED`, and the design
    it returns is the last iterate.

    Attributes:
        learning_rate: the step size.
        resample: False evaluates every step on one sample set, drawn once from the key;
            True draws a fresh set for step k from `fold_in(key, k)`.

    Example:
        >>> result = assay.optimize(
        ...     toy_problem,
        ...     key=jax.random.key(0),
        ...     samples=64,
        ...     method=assay.Adam(learning_rate=0.1, resample=True),
        ...     max_iterations=20,
        ... )
        >>> result.status, result.iterations, result.message
        (<Status.CONVERGED: 'converged'>, 20, 'completed 20 Adam steps')
    """

    learning_rate: float = 1e-2
    resample: bool = False

    name: ClassVar[str] = "adam"

    def __post_init__(self) -> None:
        rate = self.learning_rate
        if not is_positive_number(rate):
            raise ValueError(f"learning_rate must be a finite number > 0, got {rate!r}")
        if not isinstance(self.resample, bool | np.bool_):
            raise ValueError(
                f"resample must be True (a fresh sample set per step) or False (one fixed set), "
                f"got {self.resample!r}"
            )

    @property
    def resamples(self) -> bool:
        """`resample`: whether step k draws a fresh sample set."""
        return bool(self.resample)

    def settings(self) -> dict[str, Any]:
        """The options, by name: `{"learning_rate": ..., "resample": ...}`."""
        return {"learning_rate": float(self.learning_rate), "resample": bool(self.resample)}

    def run(self, task: Minimization) -> Outcome:
        """`task.max_iterations` Adam steps from `task.x0`; see `Method.run`.

        Step `k` evaluates the gradient on the sample set the evaluator gives for step `k`
        (fixed, or fresh per step); `task.on_iteration` sees each evaluated design.
        """
        evaluator, max_iterations = task.evaluator, task.max_iterations
        optimizer = optax.adam(self.learning_rate)
        low, high = jnp.asarray(task.lower), jnp.asarray(task.upper)

        @jax.jit
        def update(x: jax.Array, state: Any, gradient: jax.Array) -> tuple[jax.Array, Any]:
            updates, state = optimizer.update(gradient, state, x)
            return jnp.clip(optax.apply_updates(x, updates), low, high), state

        x = jnp.asarray(task.x0)
        state = optimizer.init(x)
        for step in range(max_iterations):
            evaluator.iteration = step
            evaluation = evaluator(np.asarray(x, dtype=np.float64), step)
            if task.on_iteration(evaluation.design):
                return Outcome(
                    np.asarray(x, dtype=np.float64), Status.STOPPED, "stopped by callback"
                )
            x, state = update(x, state, jnp.asarray(evaluation.gradient, dtype=x.dtype))
        message = f"completed {max_iterations} Adam steps"
        return Outcome(np.asarray(x, dtype=np.float64), Status.CONVERGED, message)
