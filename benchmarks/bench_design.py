"""What tail-aware design costs: a CVaR term in the objective, and several starts.

Issue targets: a CVaR term adds at most 20% to value and gradient; eight starts take at most
four times the wall time of one.

Value and gradient of the objective at N = 512 on the AGV case (corrected variant, initial
design, sharded over both cores as `assay.optimize` runs it), for the default risk
mean + 0.1 variance (the baseline) and for it plus a CVaR at 0.99 of the certified metric
(max_estimation_error: a second metric of the same simulations), of the cost, and of the cost
in the smooth form, all measured in the same run. Then whole `assay.optimize` runs of the same
problem (L-BFGS-B, 20 iterations at most, compilation included) with one start and with eight,
their designs evaluated a round at a time in one batch.
"""

from __future__ import annotations

import jax

import assay
from assay._sharding import shard_batch
from assay.cases import agv
from assay.objective import make_value_and_grad
from assay.risk import DEFAULT, Risk, cvar
from benchmarks._timing import seconds

SAMPLES = 512
STARTS = 8
ITERATIONS = 20

RISKS: dict[str, Risk] = {
    "mean + 0.1 variance (baseline)": DEFAULT,
    "+ 2 cvar(0.99, max_estimation_error)": DEFAULT + 2.0 * cvar(0.99, "max_estimation_error"),
    "+ 2 cvar(0.99) of the cost": DEFAULT + 2.0 * cvar(0.99),
    "+ 2 cvar(0.99, smooth=0.01) of the cost": DEFAULT + 2.0 * cvar(0.99, smooth=0.01),
}


def rows() -> list[tuple[str, float, str]]:
    problem = agv.problem("corrected")
    phis = shard_batch(problem.sample_exogenous(jax.random.key(0), SAMPLES))
    flat = problem.flatten(problem.design)
    functions = {}
    for label, risk in RISKS.items():
        functions[label] = jax.jit(make_value_and_grad(problem, risk, "ad"))
        jax.block_until_ready(functions[label](flat, phis))  # compile
    # Interleaved, the fastest of 20 calls each: a slower stretch of the machine falls on every
    # risk alike.
    times = dict.fromkeys(RISKS, float("inf"))
    for _ in range(20):
        for label, function in functions.items():
            times[label] = min(times[label], seconds(lambda f=function: f(flat, phis)))
    baseline = times["mean + 0.1 variance (baseline)"]
    result = []
    for label, elapsed in times.items():
        result.append((f"value+grad N=512, {label}", elapsed * 1e3, "ms"))
        if elapsed is not baseline:
            result.append((f"  ratio to the baseline ({label})", elapsed / baseline, "ratio"))
    single = seconds(lambda: _optimize(problem, 1))
    several = seconds(lambda: _optimize(problem, STARTS))
    result += [
        (f"optimize, 1 start, {ITERATIONS} iterations at most", single, "s"),
        (f"optimize, {STARTS} starts, {ITERATIONS} iterations at most", several, "s"),
        (f"{STARTS} starts / 1 start, wall time", several / single, "ratio"),
    ]
    return result


def _optimize(problem: assay.DesignProblem, starts: int) -> assay.OptimizeResult:
    return assay.optimize(
        problem, key=jax.random.key(0), samples=SAMPLES, max_iterations=ITERATIONS, starts=starts
    )
