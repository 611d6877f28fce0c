"""Several starts of one optimization: where they start, and one compiled batch for them all.

`assay.optimize(..., starts=K)` optimizes the given design and K - 1 others on the same sample
set. `start_designs` places them; `BatchedObjective` evaluates every start's requested design
in one call of one compiled function (`vmap` over the designs), so that the starts share one
compilation and the simulations of a round run as one batch over the host devices. Each start
runs its method in a thread of its own and asks for its designs as a single run would; a round
is evaluated once every running start has asked (a finished start leaves the round).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats
from scipy.stats import qmc

from assay._types import Exogenous

STARTS_FOLD = 2**32 - 2
"""What the starts' placement folds into the optimization's key (`fold_in(key, STARTS_FOLD)`)."""

PERTURBATION = 0.5
"""An entry without a finite box starts at θ0_i + PERTURBATION · s_i · z, z standard normal
(by Latin hypercube), s_i = |θ0_i|, or 1 where θ0_i = 0."""


def start_designs(
    x0: np.ndarray, lower: np.ndarray, upper: np.ndarray, count: int, seed: Any
) -> list[np.ndarray]:
    """The flat designs `count` starts begin at: `x0`, then `count - 1` by Latin hypercube.

    An entry with finite bounds on both sides is spread over its box (one start per stratum of
    the box's `count - 1` equal slices); any other entry is perturbed around its initial value,
    `x0_i + PERTURBATION * s_i * z` with z the standard normal quantile of its stratum, and
    reflected into a bound it has on one side.

    Args:
        x0: the given flat design (float64).
        lower, upper: the flat bounds (`-inf` / `inf` where unbounded).
        count: the number of starts, >= 1.
        seed: the seed of the hypercube's generator (`numpy.random.default_rng(seed)`).

    Example:
        >>> designs = start_designs(
        ...     np.array([0.5, 2.0]), np.array([0.0, -np.inf]), np.array([1.0, np.inf]), 4, 0
        ... )
        >>> len(designs), designs[0].tolist()
        (4, [0.5, 2.0])
        >>> sorted(int(d[0] * 3) for d in designs[1:])  # one start per third of the box
        [0, 1, 2]
    """
    if count == 1:
        return [x0]
    rng = np.random.default_rng(seed)
    u = qmc.LatinHypercube(d=x0.size, rng=rng).random(count - 1)
    has_lower, has_upper = np.isfinite(lower), np.isfinite(upper)
    boxed = has_lower & has_upper
    scale = np.where(x0 != 0.0, np.abs(x0), 1.0)
    spread = x0 + PERTURBATION * scale * scipy.stats.norm.ppf(u)
    # Reflect into a one-sided bound, so that the starts keep their spread beside it.
    below = has_lower & ~boxed
    spread[:, below] = lower[below] + np.abs(spread[:, below] - lower[below])
    above = has_upper & ~boxed
    spread[:, above] = upper[above] - np.abs(upper[above] - spread[:, above])
    spread[:, boxed] = lower[boxed] + u[:, boxed] * (upper[boxed] - lower[boxed])
    return [x0, *(np.asarray(row, dtype=np.float64) for row in spread)]


class BatchedObjective:
    """One compiled value-and-gradient function for `count` starts, evaluated a round at a time.

    Args:
        function: `(flat_design, phis) -> (objective, gradient, ObjectiveTerms)`, not jitted.
        phis: the fixed sample set every start shares.
        example: a flat design of the right shape and dtype.
        count: the number of starts.
    """

    def __init__(
        self, function: Callable[..., Any], phis: Exogenous, example: np.ndarray, count: int
    ) -> None:
        self._phis = phis
        self._count = count
        designs = jnp.broadcast_to(jnp.asarray(example), (count, example.size))
        began = time.perf_counter()
        batched = jax.vmap(function, in_axes=(0, None))
        self._compiled = jax.jit(batched).lower(designs, phis).compile()
        self.compile_time = time.perf_counter() - began
        self._condition = threading.Condition()
        self._pending: dict[int, jax.Array] = {}
        self._results: dict[int, Any] = {}
        self._active = set(range(count))
        self._last: list[jax.Array] = [designs[0]] * count
        self.rounds = 0
        """How many batched calls were made."""

    def slot(self, start: int) -> Callable[[jax.Array, Exogenous], Any]:
        """The value-and-gradient function of one start, as an `Evaluator` calls it (its
        sample set argument is the shared one)."""

        def evaluate(design: jax.Array, phis: Exogenous) -> Any:
            return self._submit(start, design)

        return evaluate

    def leave(self, start: int) -> None:
        """The start has finished (or failed): later rounds do not wait for it."""
        with self._condition:
            self._active.discard(start)
            self._run_round_if_ready()

    def _submit(self, start: int, design: jax.Array) -> Any:
        with self._condition:
            self._pending[start] = design
            self._run_round_if_ready()
            while start not in self._results:
                self._condition.wait()
            result = self._results.pop(start)
        if isinstance(result, _Failure):
            raise result.error
        return result

    def _run_round_if_ready(self) -> None:
        """With the lock held: evaluate the round once every running start has asked."""
        if not self._pending or not self._active <= set(self._pending):
            return
        # A start that is not asking this round repeats its last design (the batch's shape,
        # and so its compilation, stays the same); its result is dropped.
        designs = [self._pending.get(start, self._last[start]) for start in range(self._count)]
        try:
            outputs = jax.block_until_ready(self._compiled(jnp.stack(designs), self._phis))
        except Exception as error:  # every start of the round gets it, none waits forever
            outputs = _Failure(error)
        self.rounds += 1
        for start in self._pending:
            self._results[start] = (
                outputs
                if isinstance(outputs, _Failure)
                else jax.tree_util.tree_map(lambda leaf, s=start: leaf[s], outputs)
            )
            self._last[start] = designs[start]
        self._pending.clear()
        self._condition.notify_all()


class _Failure:
    """The error a round raised, handed to each start of the round to raise in its thread."""

    def __init__(self, error: Exception) -> None:
        self.error = error
