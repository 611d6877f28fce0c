"""Timing helpers shared by the benchmark modules."""

import time
from collections.abc import Callable
from typing import Any

import jax

from assay._keys import optimization_key
from assay.optimize import optimize
from assay.problem import DesignProblem


def best_of(function: Callable[[], Any], repeats: int = 20) -> float:
    """The fastest of `repeats` calls, in seconds, each blocked until its result is ready."""
    jax.block_until_ready(function())
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        jax.block_until_ready(function())
        times.append(time.perf_counter() - started)
    return min(times)


def seconds(function: Callable[[], Any]) -> float:
    """Wall time of one call, blocked until its result is ready."""
    started = time.perf_counter()
    jax.block_until_ready(function())
    return time.perf_counter() - started


def optimization_rows(problem: DesignProblem, samples: int) -> list[tuple[str, float, str]]:
    """The optimization `assay run` does with seed 0 (its key, N = `samples`, λ = 0.1,
    L-BFGS-B), timed with its compilation, and its iteration and evaluation counts."""
    started = time.perf_counter()
    result = optimize(problem, key=optimization_key(0), samples=samples)
    elapsed = time.perf_counter() - started
    return [
        (f"optimization, {problem.name}, compile included", elapsed, "s"),
        ("optimization iterations / evaluations", result.iterations, f"/{result.evaluations}"),
    ]
