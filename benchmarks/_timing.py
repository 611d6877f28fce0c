"""Timing helpers shared by the benchmark modules."""

import json
import os
import subprocess
import sys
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


def on_one_device(code: str) -> dict[str, Any]:
    """Run `code` in a child process with one host device (the device count is fixed when JAX
    starts) and return the JSON object it prints last; `code` prints it as
    `json.dumps({"devices": len(jax.devices()), ...})`, and a child with another device count
    is an error."""
    environment = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=1")
    output = subprocess.run(
        [sys.executable, "-c", code], env=environment, capture_output=True, text=True, check=True
    ).stdout
    figures = json.loads(output.strip().splitlines()[-1])
    if figures.get("devices") != 1:
        raise RuntimeError(f"the one-device child process had {figures.get('devices')} devices")
    return figures
