"""Timing helpers shared by the benchmark modules."""

import time
from collections.abc import Callable
from typing import Any

import jax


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
