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
from assay.failure.query import FailureQuery
from assay.failure.result import FailureProbability

__all__ = ["BLOCK", "check_runs_finite", "monte_carlo"]

BLOCK = 1000
"""Simulations per block of draws; block `b` draws from `jax.random.fold_in(key, b)`."""


def monte_carlo(query: FailureQuery, *, simulations: int, chunk_size: int) -> FailureProbability:
    """The failure fraction of `simulations` runs, with its exact Clopper-Pearson interval.

    Arguments are checked by `assay.failure_probability`, which calls this for `method="mc"`;
    `chunk_size` is a positive multiple of `BLOCK`.

    Raises:
        ValueError: a run's metric is not finite (the message names the run and its block).

    Example:
        >>> query = FailureQuery(toy_problem, jnp.array([1.0]), jax.random.key(0), "cost",
        ...                      2.0, 0.95)
        >>> result = monte_carlo(query, simulations=2000, chunk_size=1000)
        >>> result.simulations, result.lower < result.estimate < result.upper
        (2000, True)
    """
    problem, key, metric = query.problem, query.key, query.metric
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
    threshold_array = jnp.asarray(query.threshold, jnp.result_type(float))
    for start in range(0, blocks, per_chunk):
        count, first_bad = chunk(query.design, threshold_array, jnp.asarray(start))
        check_runs_finite(int(first_bad), simulations, metric, "", "jax.random.fold_in(key, {})")
        failures += int(count)
    estimate = failures / simulations
    lower, upper = clopper_pearson(failures, simulations, query.confidence)
    spread = math.sqrt((1.0 - estimate) / (simulations * estimate)) if failures else math.inf
    return query.result(
        "mc",
        estimate=estimate,
        lower=lower,
        upper=upper,
        exact=True,
        simulations=simulations,
        failures=failures,
        effective_sample_size=float(simulations),
        coefficient_of_variation=spread,
    )


def check_runs_finite(first_bad: int, runs: int, metric: str, stage: str, drawn: str) -> None:
    """Refuse a run whose metric is not finite: a failure must be decidable.

    Args:
        first_bad: the first run whose metric is not finite, or `runs` when none is.
        runs: the runs counted.
        metric: the metric's name.
        stage: which runs these are, appended to "run N" (e.g. " of the estimate"), or "".
        drawn: the key a block was drawn from, with `{}` for the block's number.

    Example:
        >>> try:
        ...     check_runs_finite(1234, 2000, "cost", "", "fold_in(key, {})")
        ... except ValueError as error:
        ...     print(str(error).split(";")[0])
        metric 'cost' is not finite in run 1234 (draw 234 of block 1, drawn from fold_in(key, 1))
    """
    if first_bad < runs:
        block = first_bad // BLOCK
        raise ValueError(
            f"metric {metric!r} is not finite in run {first_bad}{stage} (draw "
            f"{first_bad % BLOCK} of block {block}, drawn from {drawn.format(block)}); a "
            "failure must be decidable: make the metric finite on every draw"
        )
