"""Timings of the box-pushing case: objective value and gradient (target <= 0.1 s at N = 512, as
`assay.optimize` runs it), forward pass, compile, memory, and the whole optimization of
`assay run manipulation --variant paper` (target < 5 min).

Each timing is the best of several calls after a warm-up (compilation) call, each ended by
`jax.block_until_ready`. Peak memory is the maximum resident set size of a fresh subprocess that
compiles and runs value and gradient at N = 512 (so it does not include this process's state).
"""

from __future__ import annotations

import subprocess
import sys

import jax

from assay._sharding import shard_batch
from assay.cases import manipulation
from assay.objective import make_value_and_grad
from assay.risk import DEFAULT
from benchmarks._timing import best_of, optimization_rows, seconds

SAMPLES = 512
REPEATS = 5

_PEAK_SCRIPT = f"""
import resource, jax
jax.config.update("jax_enable_x64", True)
from assay.cases import manipulation
problem = manipulation.problem("corrected")
with jax.numpy_rank_promotion("allow"):
    phis = problem.sample_exogenous(jax.random.key(0), {SAMPLES})
f = jax.jit(jax.value_and_grad(lambda d: problem.objective(d, phis, 0.1)))
jax.block_until_ready(f(problem.design))
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def _peak_rss_gib() -> float:
    out = subprocess.run(
        [sys.executable, "-c", _PEAK_SCRIPT], check=True, capture_output=True, text=True
    )
    return int(out.stdout.strip().splitlines()[-1]) / 2**20  # ru_maxrss is in KiB on Linux


def rows() -> list[tuple[str, float, str]]:
    """(figure, value, unit) for the corrected variant in float64, and the paper variant's
    optimization.

    Value and gradient are timed as `assay.optimize` runs them (the draws sharded over the host
    devices, `make_value_and_grad`), beside the same objective unsharded as the baseline.
    """
    x64 = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        problem = manipulation.problem("corrected")
        with jax.numpy_rank_promotion("allow"):
            phis = problem.sample_exogenous(jax.random.key(0), SAMPLES)
        design, flat, sharded = problem.design, problem.flatten(problem.design), shard_batch(phis)
        value_and_grad = jax.jit(jax.value_and_grad(lambda d: problem.objective(d, phis, 0.1)))
        as_optimized = jax.jit(make_value_and_grad(problem, DEFAULT, "ad"))
        forward = jax.jit(lambda f, p: problem.evaluate(problem.unflatten(f), p, "cost"))
        compile_s = seconds(lambda: as_optimized(flat, sharded))
        devices = len(jax.devices())
        return [
            (
                f"manipulation value+grad N={SAMPLES}, {devices} devices",
                best_of(lambda: as_optimized(flat, sharded), REPEATS),
                "s",
            ),
            (
                f"manipulation value+grad N={SAMPLES}, unsharded (baseline)",
                best_of(lambda: value_and_grad(design), REPEATS),
                "s",
            ),
            (
                f"manipulation forward N={SAMPLES}, {devices} devices",
                best_of(lambda: forward(flat, sharded), REPEATS),
                "s",
            ),
            ("manipulation compile value+grad", compile_s, "s"),
            (f"manipulation peak RSS value+grad N={SAMPLES}", _peak_rss_gib(), "GiB"),
            *optimization_rows(manipulation.problem("paper"), SAMPLES),
        ]
    finally:
        jax.config.update("jax_enable_x64", x64)


if __name__ == "__main__":
    for name, value, unit in rows():
        print(f"{name:45s} {value:12.3f} {unit}")
