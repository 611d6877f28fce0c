"""Timings of the AGV case: objective value and gradient, forward batches, compile time.

Each figure is the best of several calls after a warm-up (compilation) call, each call ended by
`jax.block_until_ready`. Figures are for whatever devices JAX sees in this process (one CPU device
unless XLA_FLAGS forces more).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from assay.cases import agv

SAMPLES = 512
FORWARD_BATCH = 20_000
REPEATS = 15


def _best_ms(function: Callable[[], Any], repeats: int = REPEATS) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(function())
        best = min(best, time.perf_counter() - start)
    return 1e3 * best


def _timed_ms(function: Callable[[], Any]) -> float:
    start = time.perf_counter()
    jax.block_until_ready(function())
    return 1e3 * (time.perf_counter() - start)


def _rows_for(dtype: Any, label: str) -> list[tuple[str, float, str]]:
    problem = agv.problem("corrected")

    def cast(tree: Any) -> Any:
        return jax.tree.map(lambda x: jnp.asarray(x, dtype), tree)

    design = cast(problem.design)
    phis = cast(problem.sample_exogenous(jax.random.key(0), SAMPLES))
    value_and_grad = jax.jit(jax.value_and_grad(lambda d: problem.objective(d, phis, 0.1)))
    forward = jax.jit(lambda d: problem.objective(d, phis, 0.1))
    compile_ms = _timed_ms(lambda: value_and_grad(design))
    _timed_ms(lambda: forward(design))

    big = cast(problem.sample_exogenous(jax.random.key(1), FORWARD_BATCH))
    metric = jax.jit(lambda d: jnp.max(problem.evaluate(d, big, "max_estimation_error")))
    _timed_ms(lambda: metric(design))
    big_ms = _best_ms(lambda: metric(design), repeats=3)
    return [
        (f"agv value+grad N={SAMPLES} ({label})", _best_ms(lambda: value_and_grad(design)), "ms"),
        (f"agv forward N={SAMPLES} ({label})", _best_ms(lambda: forward(design)), "ms"),
        (f"agv compile value+grad ({label})", compile_ms / 1e3, "s"),
        (f"agv forward simulations/s ({label})", FORWARD_BATCH / (big_ms / 1e3), "sims/s"),
    ]


def rows() -> list[tuple[str, float, str]]:
    """(figure, value, unit) for float32 and float64, measured on the corrected variant."""
    x64 = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        return _rows_for(jnp.float32, "float32") + _rows_for(jnp.float64, "float64")
    finally:
        jax.config.update("jax_enable_x64", x64)


if __name__ == "__main__":
    for name, value, unit in rows():
        print(f"{name:45s} {value:12.2f} {unit}")
