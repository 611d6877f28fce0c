"""Failure-mode search and rare-event probabilities on the optimized AGV design (issue #19).

The design is the one `assay run agv` optimizes (corrected variant, seed 0, N = 512, L-BFGS-B).
The threshold is the empirical 1 - 1e-4 quantile of the certified metric (the worst estimation
error) over 10^6 runs from a key of its own, so crude Monte Carlo exceeds it about once in
10^4 runs. Then, each with a key of its own:

- distinct failing draws found per 100,000 simulations by `falsify`'s MALA, HMC and RMH chains
  (32 chains of 400 steps) and by plain prior sampling (`"random"`, 32 x 4,000 draws, enough to
  see about 13 failures at 1e-4), and the best chain method's rate over random sampling's
  (issue target: at least 10);
- importance sampling's estimate at 20,000 simulations beside crude Monte Carlo's on 10^6 runs:
  both with their 95% intervals, whether the Monte Carlo estimate lies inside the importance
  sampling interval (1 or 0), and the ratio of their simulations (issue target: agreement at
  10 times fewer simulations or better);
- subset simulation's estimate (1,000 samples per level) and its approximate interval beside
  the same crude Monte Carlo reference.
"""

from __future__ import annotations

import jax
import numpy as np

from assay import failure_probability, falsify, optimize
from assay._keys import optimization_key
from assay.cases import agv

METRIC = "max_estimation_error"
REFERENCE_RUNS = 1_000_000
TAIL = 1e-4
"""The threshold's exceedance probability in the reference runs."""

IS_SIMULATIONS = 20_000


def _threshold(problem, design) -> float:
    """The empirical 1 - `TAIL` quantile of the metric over `REFERENCE_RUNS` runs."""
    chunk = 10_000

    @jax.jit
    def values(key):
        return problem.evaluate(design, problem.sample_exogenous(key, chunk), METRIC)

    keys = jax.random.split(jax.random.key(101), REFERENCE_RUNS // chunk)
    runs = np.concatenate([np.asarray(values(k)) for k in keys])
    return float(np.sort(runs)[-round(TAIL * REFERENCE_RUNS)])


def rows() -> list[tuple[str, float, str]]:
    problem = agv.problem()
    design = optimize(problem, key=optimization_key(0), samples=512).design
    threshold = _threshold(problem, design)
    result = [(f"threshold ({METRIC}, 1 - 1e-4 quantile of 10^6 runs)", threshold, "m")]
    rates = {}
    for method in ("mala", "hmc", "rmh", "random"):
        steps = 4000 if method == "random" else 400
        found = falsify(
            problem,
            design,
            key=jax.random.key(0),
            metric=METRIC,
            threshold=threshold,
            method=method,
            chains=32,
            steps=steps,
        )
        rates[method] = 1e5 * found.failures / found.simulations
        result.append((f"falsify {method}: failures per 100,000 simulations", rates[method], ""))
    best = max(rates[m] for m in ("mala", "hmc", "rmh"))
    ratio = best / rates["random"] if rates["random"] else float("inf")
    result.append(("best chain method / random sampling, failures per simulation", ratio, "ratio"))
    question = dict(metric=METRIC, threshold=threshold)
    crude = failure_probability(
        problem, design, key=jax.random.key(102), **question, simulations=REFERENCE_RUNS
    )
    weighted = failure_probability(
        problem,
        design,
        key=jax.random.key(103),
        **question,
        method="is",
        simulations=IS_SIMULATIONS,
    )
    inside = weighted.lower <= crude.estimate <= weighted.upper
    levels = failure_probability(
        problem, design, key=jax.random.key(104), **question, method="subset"
    )
    return [
        *result,
        ("crude Monte Carlo estimate (10^6 runs)", crude.estimate, ""),
        ("crude Monte Carlo 95% interval, lower", crude.lower, ""),
        ("crude Monte Carlo 95% interval, upper", crude.upper, ""),
        (f"importance sampling estimate ({IS_SIMULATIONS:,} simulations)", weighted.estimate, ""),
        ("importance sampling 95% interval, lower", weighted.lower, ""),
        ("importance sampling 95% interval, upper", weighted.upper, ""),
        ("importance sampling effective sample size", weighted.effective_sample_size, ""),
        ("Monte Carlo estimate inside the importance sampling interval", float(inside), "1/0"),
        ("Monte Carlo / importance sampling simulations", REFERENCE_RUNS / IS_SIMULATIONS, "ratio"),
        (f"subset simulation estimate ({levels.simulations:,} simulations)", levels.estimate, ""),
        ("subset simulation approximate 95% interval, lower", levels.lower, ""),
        ("subset simulation approximate 95% interval, upper", levels.upper, ""),
        (
            "Monte Carlo estimate inside the subset simulation interval",
            float(levels.lower <= crude.estimate <= levels.upper),
            "1/0",
        ),
        (
            "Monte Carlo / subset simulation simulations",
            REFERENCE_RUNS / levels.simulations,
            "ratio",
        ),
    ]
