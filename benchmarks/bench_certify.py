"""Certification throughput: block maxima on a simple problem and on the AGV case.

The device count is a process setting (`XLA_FLAGS=--xla_force_host_platform_device_count=2`
before JAX starts); this measures whatever the current process has and reports it.
"""

from __future__ import annotations

import importlib.util
import time

import jax
import jax.numpy as jnp
import numpyro.distributions as dist

from assay.certify.sampling import block_maxima
from assay.problem import DesignProblem

Row = tuple[str, float, str]


def _simple() -> DesignProblem:
    return DesignProblem(
        jnp.array([1.0]),
        exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Uniform(0.0, 1.0)},
        simulate=lambda theta, phi: theta[0] * phi["a"] + phi["b"],
        cost=lambda trace: trace,
    )


def _throughput(problem: DesignProblem, metric: str, blocks: int, block_size: int) -> list[float]:
    """[simulations/s including compilation, simulations/s after the first chunk, seconds]."""
    began = time.perf_counter()
    result = block_maxima(
        problem,
        problem.design,
        key=jax.random.key(0),
        metric=metric,
        blocks=blocks,
        block_size=block_size,
    )
    seconds = time.perf_counter() - began
    steady_time = result.timings["sampling"] - result.timings["first_chunk"]
    steady_sims = result.simulations - min(result.chunk_blocks, blocks) * block_size
    steady = steady_sims / steady_time if steady_sims > 0 and steady_time > 0 else float("nan")
    return [result.simulations / seconds, steady, seconds]


def rows() -> list[Row]:
    """Benchmark rows `(name, value, unit)`."""
    devices = len(jax.devices())
    result: list[Row] = [("JAX devices in this process", float(devices), "devices")]
    overall, steady, _ = _throughput(_simple(), "cost", blocks=1000, block_size=1000)
    result += [
        ("block maxima, simple problem, 1000x1000 (incl. compile)", overall, "simulations/s"),
        ("block maxima, simple problem, after first chunk", steady, "simulations/s"),
    ]
    if importlib.util.find_spec("assay.cases.agv") is not None:
        from assay.cases import agv

        overall, steady, seconds = _throughput(
            agv.problem(), "max_estimation_error", blocks=1000, block_size=1000
        )
        result += [
            (f"AGV 1000x1000 simulations on {devices} device(s)", seconds, "s"),
            ("AGV block maxima, after first chunk", steady, "simulations/s"),
        ]
    return result


if __name__ == "__main__":
    for name, value, unit in rows():
        print(f"{name:<60} {value:>14.4g} {unit}")
