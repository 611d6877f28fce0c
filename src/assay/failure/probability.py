"""`failure_probability`: how likely a run's metric is above a threshold, with an interval.

The entry checks its arguments before any simulation and runs the method asked for: crude
Monte Carlo (`assay.failure.monte_carlo`), importance sampling (`assay.failure.importance`) or
subset simulation (`assay.failure.subset`).
"""

from __future__ import annotations

import math

from assay._batch import check_key
from assay._types import Design, Key
from assay.failure._checks import check_design, confidence_level, finite_number, positive_integer
from assay.failure.importance import importance_sampling
from assay.failure.monte_carlo import BLOCK, monte_carlo
from assay.failure.query import FailureQuery
from assay.failure.result import FailureProbability
from assay.failure.subset import subset_simulation
from assay.problem import DesignProblem

__all__ = ["METHODS", "failure_probability"]

METHODS = ("mc", "is", "subset")
"""The methods of `failure_probability`."""

_OPTIONS = {
    "mc": ("chunk_size",),
    "is": ("chunk_size", "p0", "max_levels", "fit_size", "components", "defensive"),
    "subset": ("p0", "max_levels", "proposal_scale"),
}
"""The options each method reads; an option that the chosen method does not read is refused."""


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
    fit_size: int | None = None,
    components: int | None = None,
    defensive: float | None = None,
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

    `method="is"` (importance sampling, `assay.failure.importance`) fits a proposal by the
    cross-entropy method: up to `max_levels` levels of `fit_size` draws each, every level the
    `p0`-quantile from the top of the last proposal's draws, each fitting a mixture of at most
    `components` Gaussians (one per cluster of the draws above it) in standard-normal
    coordinates, mixed with the prior itself at weight `defensive`, which bounds the weights
    by 1 / `defensive` (Hesterberg 1995). The rest of `simulations` estimate the probability
    as the mean of the weighted failure indicators. Its interval is the asymptotic normal one
    from their sample variance, clipped to [0, 1]; `effective_sample_size` is Kish's over the
    failing draws, and when it is below 100 a warning is logged (logger "assay.failure") and
    the interval is Hoeffding's for summands bounded by 1 / `defensive` (valid, wide). It
    reaches 1e-5 in a few tens of thousands of runs in low dimension; a Gaussian mixture
    fitted from `fit_size` draws degrades with the number of exogenous coordinates, where
    `"subset"` holds. Same requirements on the exogenous names as `"subset"`.

    Args:
        problem: the design problem.
        design: the design to simulate (a pytree like `problem.design`, inside its bounds).
        key: the random key (assay never defaults one).
        metric: `"cost"` or a name in `problem.metrics`.
        threshold: a failure is a run whose metric is above this finite number.
        method: `"mc"`, `"is"` or `"subset"`.
        simulations: `"mc"`: the runs (default 100,000); `"is"`: every run, the fitting's
            included (default 20,000; at least `2 * fit_size`: the fitting uses at most half);
            `"subset"`: the samples of each level (Au and Beck's N, default 1,000), a multiple
            of `1 / p0`. The result's `simulations` is the total run.
        confidence: the interval's two-sided confidence, in (0, 1).
        chunk_size: `"mc"` and `"is"`: runs simulated at a time (default 10,000; a multiple
            of 1,000), which bounds the memory used and does not change the result.
        p0: `"subset"` and `"is"`: each intermediate level's conditional probability (default
            0.1), in (0, 0.5].
        max_levels: `"subset"` and `"is"`: the most intermediate levels (default 20 and 10).
        proposal_scale: `"subset"` only: the Crank-Nicolson step over the seeds' standard
            deviation in each standard-normal coordinate, fixed (default: adapted toward an
            acceptance of 0.44, from 0.6).
        fit_size: `"is"` only: the draws of each cross-entropy level (default 1,000).
        components: `"is"` only: the most Gaussians in the proposal (default 4).
        defensive: `"is"` only: the prior's weight in the proposal (default 0.1), in (0, 1).

    Returns:
        The estimate, its interval and the method's diagnostics.

    Raises:
        ValueError: an argument is invalid (the message says which and what to pass), an
            option belongs to another method, or a run's metric is not finite.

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
        "fit_size": fit_size,
        "components": components,
        "defensive": defensive,
    }
    for name, value in chosen.items():
        if value is not None and name not in _OPTIONS[method]:
            readers = [f"method={other!r}" for other in METHODS if name in _OPTIONS[other]]
            raise ValueError(
                f"{name} is an option of {' and '.join(readers)}, not of method={method!r}; "
                f"leave it out or pass {' or '.join(readers)}"
            )
    if not isinstance(metric, str):
        raise ValueError(f"metric must be a metric's name, got {metric!r}")
    problem.metric(metric)
    threshold = finite_number(threshold, "threshold", "a failure is a run above it")
    confidence = confidence_level(confidence)
    check_design(problem, design)
    if method in ("mc", "is"):
        chunk = positive_integer(10_000 if chunk_size is None else chunk_size, "chunk_size")
        if chunk % BLOCK:
            raise ValueError(
                f"chunk_size must be a multiple of {BLOCK} (the runs of one block of draws), "
                f"got {chunk}; pass {max(BLOCK, chunk - chunk % BLOCK)}"
            )
    query = FailureQuery(problem, design, key, metric, threshold, confidence)
    if method == "is":
        return _importance(
            query,
            simulations=simulations,
            chunk_size=chunk,
            p0=p0,
            max_levels=max_levels,
            fit_size=fit_size,
            components=components,
            defensive=defensive,
        )
    if method == "mc":
        runs = positive_integer(100_000 if simulations is None else simulations, "simulations")
        return monte_carlo(query, simulations=runs, chunk_size=chunk)
    level = finite_number(0.1 if p0 is None else p0, "p0", "a probability in (0, 0.5]")
    if not 0.0 < level <= 0.5:
        raise ValueError(f"p0 must be in (0, 0.5], e.g. 0.1; got {level!r}")
    size = positive_integer(1_000 if simulations is None else simulations, "simulations")
    seeds = round(size * level)
    if seeds < 1 or not math.isclose(size * level, seeds) or size % seeds or size == seeds:
        states = max(2, round(1.0 / level))
        raise ValueError(
            f"simulations={size} and p0={level!r} do not split into chains: simulations * p0 "
            f"must be a whole number of seeds that divides simulations; pass simulations="
            f"{max(states, size - size % states)} or a p0 of 1 / (a whole number)"
        )
    if proposal_scale is not None:
        proposal_scale = finite_number(proposal_scale, "proposal_scale", "a positive step")
        if proposal_scale <= 0:
            raise ValueError(f"proposal_scale must be positive, got {proposal_scale!r}")
    return subset_simulation(
        query,
        level_size=size,
        p0=level,
        max_levels=positive_integer(20 if max_levels is None else max_levels, "max_levels"),
        proposal_scale=proposal_scale,
    )


def _importance(
    query: FailureQuery,
    *,
    simulations: int | None,
    chunk_size: int,
    p0: float | None,
    max_levels: int | None,
    fit_size: int | None,
    components: int | None,
    defensive: float | None,
) -> FailureProbability:
    """`method="is"`'s own options checked and defaulted, then `importance_sampling`."""
    level = finite_number(0.1 if p0 is None else p0, "p0", "a probability in (0, 0.5]")
    if not 0.0 < level <= 0.5:
        raise ValueError(f"p0 must be in (0, 0.5], e.g. 0.1; got {level!r}")
    alpha = finite_number(
        0.1 if defensive is None else defensive, "defensive", "the prior's weight in (0, 1)"
    )
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"defensive must be in (0, 1), e.g. 0.1; got {alpha!r}")
    size = positive_integer(1_000 if fit_size is None else fit_size, "fit_size")
    if size < 2:
        raise ValueError(f"fit_size must be at least 2 (draws per level), got {size}")
    runs = positive_integer(20_000 if simulations is None else simulations, "simulations")
    if runs < 2 * size:
        raise ValueError(
            f"simulations={runs} leaves no room for the estimate after a fitting level of "
            f"fit_size={size} (the fitting uses at most half of simulations); pass simulations="
            f"{2 * size} or more, or a smaller fit_size"
        )
    return importance_sampling(
        query,
        simulations=runs,
        chunk_size=chunk_size,
        fit_size=size,
        p0=level,
        max_levels=positive_integer(10 if max_levels is None else max_levels, "max_levels"),
        components=positive_integer(4 if components is None else components, "components"),
        defensive=alpha,
    )
