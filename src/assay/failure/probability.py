"""`failure_probability`: how likely a run's metric is above a threshold, with an interval.

The entry checks its arguments before any simulation and runs the method asked for: crude
Monte Carlo (`assay.failure.monte_carlo`) or subset simulation (`assay.failure.subset`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from assay._batch import check_key
from assay._design_text import bound_rows
from assay._types import Design, Key
from assay.failure.monte_carlo import BLOCK, monte_carlo
from assay.failure.result import FailureProbability
from assay.failure.subset import subset_simulation
from assay.problem import DesignProblem

__all__ = ["METHODS", "failure_probability"]

METHODS = ("mc", "subset")
"""The methods of `failure_probability`."""

_OPTIONS = {"mc": ("chunk_size",), "subset": ("p0", "max_levels", "proposal_scale")}
"""The options only one method reads."""


def failure_probability(
    problem: DesignProblem,
    design: Design,
    *,
    key: Key,
    metric: str,
    threshold: float,
    method: str = "mc",
    simulations: int | None = None,
    confidence: float = 0.95,
    chunk_size: int | None = None,
    p0: float | None = None,
    max_levels: int | None = None,
    proposal_scale: float | None = None,
) -> FailureProbability:
    """The probability that a run of `design` fails: its `metric` is above `threshold`.

    `method="mc"` (crude Monte Carlo) counts the failures among `simulations` independent
    runs; its interval is exact (Clopper-Pearson): it holds with at least the stated
    confidence for any probability. It needs about 100 / p runs to see 100 failures, so it
    suits probabilities down to about 1e-4. Run `i` draws its exogenous parameters from
    `jax.random.fold_in(key, i // 1000)` (blocks of `BLOCK` = 1000 runs), whatever the chunk
    size.

    `method="subset"` (subset simulation, Au and Beck 2001) writes a small probability as a
    product of conditional ones of about `p0` each, estimated from Markov chains (adaptive
    conditional sampling, a Crank-Nicolson move run by BlackJAX's Metropolis-Hastings) over
    the exogenous parameters in standard-normal coordinates. It needs about
    N log(p) / log(p0) runs for N samples per level, so it reaches 1e-6 and below. Its
    interval is approximate: a log-normal interval from Au and Beck's coefficient of
    variation, taken at their upper end for correlated levels (`assay.failure.subset`), which
    held the truth in 99.8-100% of 95% intervals on the closed-form problems of
    docs/failure.md, in two dimensions and ten. Every varying exogenous name needs a
    continuous support and the problem no joint `sampler`.

    Args:
        problem: the design problem.
        design: the design to simulate (a pytree like `problem.design`, inside its bounds).
        key: the random key (assay never defaults one).
        metric: `"cost"` or a name in `problem.metrics`.
        threshold: a failure is a run whose metric is above this finite number.
        method: `"mc"` or `"subset"`.
        simulations: `"mc"`: the runs (default 100,000); `"subset"`: the samples of each level
            (Au and Beck's N, default 1,000), a multiple of `1 / p0`. The result's
            `simulations` is the total run.
        confidence: the interval's two-sided confidence, in (0, 1).
        chunk_size: `"mc"` only: runs simulated at a time (default 10,000; a multiple of
            1,000), which bounds the memory used and does not change the result.
        p0: `"subset"` only: each intermediate level's conditional probability (default 0.1),
            in (0, 0.5].
        max_levels: `"subset"` only: the most intermediate levels (default 20).
        proposal_scale: `"subset"` only: the Crank-Nicolson step over the seeds' standard
            deviation in each standard-normal coordinate, fixed (default: adapted toward an
            acceptance of 0.44, from 0.6).

    Returns:
        The estimate, its interval and the method's diagnostics.

    Raises:
        ValueError: an argument is invalid (the message says which and what to pass), an
            option belongs to the other method, or a run's metric is not finite.

    Example:
        >>> result = assay.failure_probability(
        ...     toy_problem, toy_problem.design, key=jax.random.key(0), metric="cost",
        ...     threshold=2.0, simulations=2000)
        >>> result.failures, result.lower < 0.0748 < result.upper  # P(a + b > 2) = 0.0748
        (148, True)
    """
    check_key(key)
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {list(METHODS)}")
    chosen = {
        "chunk_size": chunk_size,
        "p0": p0,
        "max_levels": max_levels,
        "proposal_scale": proposal_scale,
    }
    for other, options in _OPTIONS.items():
        given = [name for name in options if chosen[name] is not None]
        if other != method and given:
            raise ValueError(
                f"{', '.join(given)} {'is an option' if len(given) == 1 else 'are options'} "
                f"of method={other!r}, not of method={method!r}; leave it out or pass "
                f"method={other!r}"
            )
    if not isinstance(metric, str):
        raise ValueError(f"metric must be a metric's name, got {metric!r}")
    problem.metric(metric)
    threshold = _finite_number(threshold, "threshold", "a failure is a run above it")
    confidence = _finite_number(confidence, "confidence", "a level in (0, 1), e.g. 0.95")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), e.g. 0.95; got {confidence!r}")
    _check_design(problem, design)
    if method == "mc":
        runs = _positive_integer(100_000 if simulations is None else simulations, "simulations")
        chunk = _positive_integer(10_000 if chunk_size is None else chunk_size, "chunk_size")
        if chunk % BLOCK:
            raise ValueError(
                f"chunk_size must be a multiple of {BLOCK} (the runs of one block of draws), "
                f"got {chunk}; pass {max(BLOCK, chunk - chunk % BLOCK)}"
            )
        return monte_carlo(
            problem,
            design,
            key=key,
            metric=metric,
            threshold=threshold,
            simulations=runs,
            confidence=confidence,
            chunk_size=chunk,
        )
    level = _finite_number(0.1 if p0 is None else p0, "p0", "a probability in (0, 0.5]")
    if not 0.0 < level <= 0.5:
        raise ValueError(f"p0 must be in (0, 0.5], e.g. 0.1; got {level!r}")
    size = _positive_integer(1_000 if simulations is None else simulations, "simulations")
    seeds = round(size * level)
    if seeds < 1 or not math.isclose(size * level, seeds) or size % seeds or size == seeds:
        states = max(2, round(1.0 / level))
        raise ValueError(
            f"simulations={size} and p0={level!r} do not split into chains: simulations * p0 "
            f"must be a whole number of seeds that divides simulations; pass simulations="
            f"{max(states, size - size % states)} or a p0 of 1 / (a whole number)"
        )
    if proposal_scale is not None:
        proposal_scale = _finite_number(proposal_scale, "proposal_scale", "a positive step")
        if proposal_scale <= 0:
            raise ValueError(f"proposal_scale must be positive, got {proposal_scale!r}")
    return subset_simulation(
        problem,
        design,
        key=key,
        metric=metric,
        threshold=threshold,
        level_size=size,
        p0=level,
        max_levels=_positive_integer(20 if max_levels is None else max_levels, "max_levels"),
        proposal_scale=proposal_scale,
        confidence=confidence,
    )


def _finite_number(value: Any, name: str, meaning: str) -> float:
    """`value` as a finite float, or a ValueError naming `name` and what it means."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise ValueError(f"{name} must be a finite number ({meaning}), got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number ({meaning}), got {value!r}")
    return float(value)


def _positive_integer(value: Any, name: str) -> int:
    """`value` as a positive int, or a ValueError naming `name`."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _check_design(problem: DesignProblem, design: Design) -> None:
    """A design of `problem`'s shape, finite and inside its bounds, or a ValueError."""
    flat = np.asarray(problem.flatten(problem.unflatten(problem.flatten(design))), np.float64)
    names = problem.entry_names
    bad = np.flatnonzero(~np.isfinite(flat))
    if bad.size:
        raise ValueError(
            f"the design has non-finite entries at {', '.join(names[i] for i in bad[:12])}; "
            "pass a finite design"
        )
    lower, upper = problem.flat_bounds()
    outside = np.flatnonzero((flat < lower) | (flat > upper))
    if outside.size:
        raise ValueError(
            "the design is outside its bounds at "
            + bound_rows(names, outside, {"value": flat, "lower": lower, "upper": upper})
            + "; pass a design inside them"
        )
