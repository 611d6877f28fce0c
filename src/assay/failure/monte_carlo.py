"""Crude Monte Carlo: count the runs whose metric is above the threshold.

The draws come in blocks of `BLOCK` simulations, block `b` from `jax.random.fold_in(key, b)`,
and the runs are the first `simulations` of them. Work is done a chunk of blocks at a time by
one compiled, vmapped function, so memory stays bounded whatever the number of runs, and the
count does not depend on the chunk size.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from assay._types import Design, Key
from assay.certify.rules import clopper_pearson
from assay.failure.result import FailureProbability
from assay.problem import DesignProblem

__all__ = ["BLOCK", "monte_carlo"]

BLOCK = 1000
"""Simulations per block of draws; block `b` draws from `jax.random.fold_in(key, b)`."""


def monte_carlo(
    problem: DesignProblem,
    design: Design,
    *,
    key: Key,
    metric: str,
    threshold: float,
    simulations: int,
    confidence: float,
    chunk_size: int,
) -> FailureProbability:
    """The failure fraction of `simulations` runs, with its exact Clopper-Pearson interval.

    Arguments are checked by `assay.failure_probability`, which calls this for `method="mc"`;
    `chunk_size` is a positive multiple of `BLOCK`.

    Raises:
        ValueError: a run's metric is not finite (the message names the run and its block).

    Example:
        >>> result = monte_carlo(toy_problem, jnp.array([1.0]), key=jax.random.key(0),
        ...                      metric="cost", threshold=2.0, simulations=2000,
        ...                      confidence=0.95, chunk_size=1000)
        >>> result.simulations, result.lower < result.estimate < result.upper
        (2000, True)
    """
    blocks = -(-simulations // BLOCK)
    per_chunk = min(chunk_size // BLOCK, blocks)

    def block(design: Design, block_key: Key, first: jax.Array) -> tuple[jax.Array, jax.Array]:
        values = problem.evaluate(design, problem.sample_exogenous(block_key, BLOCK), metric)
        return values, first + jnp.arange(BLOCK)

    @jax.jit
    def chunk(design: Design, threshold: jax.Array, start: jax.Array) -> tuple[jax.Array, ...]:
        indices = start + jnp.arange(per_chunk)
        keys = jax.vmap(lambda b: jax.random.fold_in(key, b))(indices)
        values, runs = jax.vmap(block, in_axes=(None, 0, 0))(design, keys, indices * BLOCK)
        counted = runs < simulations
        failures = jnp.sum(counted & (values > threshold))
        bad = counted & ~jnp.isfinite(values)
        return failures, jnp.min(jnp.where(bad, runs, simulations))

    failures = 0
    threshold_array = jnp.asarray(threshold, jnp.result_type(float))
    for start in range(0, blocks, per_chunk):
        count, first_bad = chunk(design, threshold_array, jnp.asarray(start))
        if int(first_bad) < simulations:
            run = int(first_bad)
            raise ValueError(
                f"metric {metric!r} is not finite in run {run} (draw {run % BLOCK} of block "
                f"{run // BLOCK}, drawn from jax.random.fold_in(key, {run // BLOCK})); a "
                "failure must be decidable: make the metric finite on every draw"
            )
        failures += int(count)
    estimate = failures / simulations
    lower, upper = clopper_pearson(failures, simulations, confidence)
    spread = math.sqrt((1.0 - estimate) / (simulations * estimate)) if failures else math.inf
    return FailureProbability(
        estimate=estimate,
        lower=lower,
        upper=upper,
        confidence=confidence,
        exact=True,
        simulations=simulations,
        method="mc",
        metric=metric,
        threshold=threshold,
        failures=failures,
        effective_sample_size=float(simulations),
        coefficient_of_variation=spread,
    )
