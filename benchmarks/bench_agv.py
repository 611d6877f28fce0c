"""The AGV case's speed targets, each beside a baseline measured in the same run.

- value and gradient of the objective at N = 512 (target <= 15 ms), sharded over both cores as
  `assay.optimize` runs it; baseline: the same on one device;
- FD / AD time for one gradient;
- the whole `assay run agv` optimization (paper variant), compilation included (target < 15 s),
  and the compile time (target < 5 s);
- block maxima of 1,000 x 1,000 simulations (target < 5 s on both cores), once the chunk is
  compiled, and the chunk's compile time apart; baseline: one device; also in single precision
  (`precision="single"`, target at least 1.5 times faster than float64), the medians of three
  round-robin runs of each.

One-device figures come from a child process, since the device count is fixed when JAX starts.
"""

from __future__ import annotations

import math
import statistics
import time
from pathlib import Path

import jax

from assay._sharding import shard_batch
from assay.cases import agv
from assay.certify.sampling import block_maxima
from assay.objective import make_value_and_grad
from assay.risk import DEFAULT
from benchmarks._timing import best_of, on_one_device, optimization_rows, seconds

SAMPLES = 512


def _gradient_figures() -> dict[str, float]:
    problem = agv.problem("corrected")
    phis = shard_batch(problem.sample_exogenous(jax.random.key(0), SAMPLES))
    flat = problem.flatten(problem.design)
    figures = {}
    for gradient in ("ad", "fd"):
        function = jax.jit(make_value_and_grad(problem, DEFAULT, gradient))
        figures[f"compile_{gradient}"] = seconds(lambda f=function: f.lower(flat, phis).compile())
        figures[gradient] = best_of(lambda f=function: f(flat, phis), repeats=10)
    return figures


def _maxima_seconds(
    blocks: int,
    precision: str = "double",
    metric: str = "max_estimation_error",
    store: Path | None = None,
) -> tuple[float, float]:
    """(seconds for `blocks` blocks of 1,000 once compiled, seconds to compile the chunk).

    The warm-up runs enough blocks for the same chunk plan as the timed run, so that the timed
    run reuses its compiled chunk (checked), and its first chunk's time gives the compile time.
    The timed run saves its maxima in `store`, where one is given.
    """
    problem = agv.problem("corrected")
    design = problem.design
    key = jax.random.key(0)
    runs = dict(key=key, metric=metric, block_size=1000, precision=precision)
    warm = block_maxima(problem, design, blocks=min(blocks, 64), start=blocks, **runs)
    started = time.perf_counter()
    timed = block_maxima(problem, design, blocks=blocks, store=store, **runs)
    elapsed = time.perf_counter() - started
    if timed.chunk_blocks != warm.chunk_blocks:
        raise RuntimeError(
            f"the warm-up planned chunks of {warm.chunk_blocks} blocks and the timed run "
            f"{timed.chunk_blocks}: the timed run would include a compilation"
        )
    chunks = -(-warm.blocks // warm.chunk_blocks)
    first = warm.timings["first_chunk"]
    later = (warm.timings["sampling"] - first) / (chunks - 1) if chunks > 1 else math.nan
    return elapsed, first - later


def _maxima_by_precision(rounds: int = 3) -> dict[str, float]:
    """Medians of `rounds` round-robin timings of 1,000 x 1,000 block maxima in float64 and
    float32, and the first float64 run's compile time: the machine's speed drifts within
    minutes, so one run of each, one after the other, can make either look faster."""
    times: dict[str, list[float]] = {"double": [], "single": []}
    compiles = []
    for _ in range(rounds):
        for precision, runs in times.items():
            elapsed, compile_seconds = _maxima_seconds(1000, precision)
            runs.append(elapsed)
            if precision == "double":
                compiles.append(compile_seconds)
    return {
        "double": statistics.median(times["double"]),
        "single": statistics.median(times["single"]),
        "compile": compiles[0],
    }


def _one_device_figures() -> dict[str, float]:
    return on_one_device(
        "import jax, json; jax.config.update('jax_enable_x64', True); "
        "from benchmarks import bench_agv as b; "
        "print(json.dumps({'devices': len(jax.devices()), 'ad': b._gradient_figures()['ad'], "
        "'maxima': b._maxima_seconds(1000)[0]}))"
    )


def rows() -> list[tuple[str, float, str]]:
    devices = len(jax.devices())
    gradient = _gradient_figures()
    optimization = optimization_rows(agv.problem("paper"), SAMPLES)
    by_precision = _maxima_by_precision()
    maxima, single_precision = by_precision["double"], by_precision["single"]
    single = _one_device_figures()
    return [
        (f"value+grad N=512, {devices} devices", gradient["ad"] * 1e3, "ms"),
        ("value+grad N=512, 1 device (baseline)", single["ad"] * 1e3, "ms"),
        ("value+grad speed-up from sharding", single["ad"] / gradient["ad"], "ratio"),
        ("FD / AD time for one gradient", gradient["fd"] / gradient["ad"], "ratio"),
        ("compile value+grad", gradient["compile_ad"], "s"),
        *optimization,
        (f"block maxima 1000 x 1000, {devices} devices (compiled)", maxima, "s"),
        ("compile block maxima chunk (about)", by_precision["compile"], "s"),
        ("block maxima 1000 x 1000, 1 device (baseline)", single["maxima"], "s"),
        (f"block maxima 1000 x 1000, {devices} devices, float32", single_precision, "s"),
        ("float32 speed-up over float64, block maxima", maxima / single_precision, "ratio"),
        ("simulations per second, both cores", 1e6 / maxima, "sims/s"),
    ]
