"""Subset simulation (Au and Beck 2001): a small probability as a product of larger ones.

P(metric > t) = P(metric > b_1) P(metric > b_2 | metric > b_1) ... P(metric > t | metric > b_m),
with each intermediate level b_i the `p0`-quantile from the top of the metric over `N` samples
of the prior conditioned on exceeding the level before. The first level's samples are plain
draws; each later level's come from Markov chains started at the samples above the new level
(`p0 N` seeds, `1 / p0` states each, the seed first) on the prior restricted to {metric > b_i}.

The chains move in standard-normal coordinates u (`assay.failure.standard_normal`), where the
prior is N(0, I), by Papaioannou et al.'s adaptive conditional sampling ("MCMC algorithms for
subset simulation", 2015): a preconditioned Crank-Nicolson proposal u' = ρ u + σ ξ, ξ ~ N(0, I),
with σ_j = min(1, λ s_j) in coordinate j (s_j the seeds' standard deviation there) and
ρ_j = sqrt(1 - σ_j²). The proposal is reversible for N(0, I), so BlackJAX's Metropolis-Hastings
(`blackjax.rmh` with the proposal's density) accepts exactly the proposals above the level,
whatever the dimension. The chains of a level run in (up to) ten groups, one after another;
after each, log λ moves by (its acceptance - 0.44) / sqrt(group number), toward the 0.44 that
Papaioannou et al. recommend. λ starts at 0.6 and each level starts from the last one's. A
name without an invertible law keeps unconstrained coordinates, and the acceptance weighs its
density relative to N(0, I). A chain's state carries its metric value, so each proposal costs
one simulation and no state is simulated twice.

The interval is approximate, a log-normal interval from a coefficient of variation δ. Each
level's δ_i is Au and Beck's: its binomial variance, inflated by the correlation of the
indicators along the chains (`squared_variation`). The levels are not independent (a level's
chains start from the last level's samples), and Au and Beck bound the total between
sqrt(Σ δ_i²) (uncorrelated levels) and Σ δ_i (fully correlated ones). The lower end, which
most implementations state, held the truth in 90% of 95% intervals on a two-normal problem at
p = 1e-5; the interval here takes the upper end, δ = Σ δ_i, which held it in all 400
(docs/failure.md has the measurements, `python -m benchmarks.subset_coverage` makes them).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats

from assay._types import Design, Key
from assay.failure._checks import check_finite
from assay.failure.query import FailureQuery, intermediate_level
from assay.failure.result import FailureProbability
from assay.failure.standard_normal import standard_normal_space
from assay.problem import DesignProblem

__all__ = ["squared_variation", "subset_simulation"]

TARGET_ACCEPTANCE = 0.44
"""The acceptance rate the adaptive proposal aims at (Papaioannou et al. 2015)."""

INITIAL_SCALE = 0.6
"""λ, the proposal's step over the seeds' standard deviation, at the first level."""

GROUPS = 10
"""The most groups of chains a level runs one after another, adapting λ after each."""


def subset_simulation(
    query: FailureQuery,
    *,
    level_size: int,
    p0: float,
    max_levels: int,
    proposal_scale: float | None,
) -> FailureProbability:
    """The probability that `metric` exceeds `threshold`, by subset simulation.

    Arguments are checked by `assay.failure_probability`, which calls this for
    `method="subset"`: `level_size * p0` is a whole number of seeds that divides `level_size`.
    The first level draws from `jax.random.fold_in(key, 0)`, level `i`'s chains from
    `fold_in(key, i)`. A proposal whose metric is not finite is rejected.

    Args:
        query: the question; every varying exogenous name of its problem needs a continuous
            support.
        level_size: samples per level (Au and Beck's N).
        p0: the conditional probability of each intermediate level.
        max_levels: the most intermediate levels.
        proposal_scale: λ, the proposal's step in each standard-normal coordinate over the
            seeds' standard deviation there (capped at a step of 1, an independent draw),
            fixed at every level; `None` adapts it toward an acceptance of 0.44, from 0.6.

    Example:
        >>> query = FailureQuery(toy_problem, jnp.array([1.0]), jax.random.key(0), "cost",
        ...                      3.0, 0.95)
        >>> result = subset_simulation(query, level_size=100, p0=0.1, max_levels=5,
        ...                            proposal_scale=None)
        >>> len(result.levels) >= 1, result.simulations == 100 + 90 * len(result.levels)
        (True, True)
    """
    problem, design, key, metric = query.problem, query.design, query.key, query.metric
    threshold = query.threshold
    space = standard_normal_space(problem, "subset")
    seeds = round(level_size * p0)
    steps = level_size // seeds
    adapt = proposal_scale is None
    log_scale = math.log(INITIAL_SCALE if proposal_scale is None else proposal_scale)
    first_level, next_level = _compiled_levels(problem, metric, seeds, steps, adapt)

    u, values = (np.asarray(x) for x in first_level(design, jax.random.fold_in(key, 0)))
    check_finite(values, metric, "the first level (drawn from jax.random.fold_in(key, 0))")
    values = values[:, None]  # (chains, states): the first level's N independent draws
    levels: list[float] = []
    conditional: list[float] = []
    acceptance: list[float] = []
    variations: list[float] = []
    while len(levels) < max_levels and np.mean(values > threshold) < p0:
        flat = values.reshape(-1)
        level = intermediate_level(flat, seeds)
        above = np.flatnonzero(flat > level)
        if not above.size:
            break  # every sample has the same metric value: the levels cannot rise
        conditional.append(above.size / flat.size)
        variations.append(squared_variation(values > level))
        points = u.reshape(flat.size, space.size)
        spread = np.std(points[above], axis=0)
        spread = np.where(spread > 0, spread, np.std(points, axis=0))
        spread = np.where(spread > 0, spread, 1.0)
        chosen = above[np.arange(seeds) % above.size]
        levels.append(level)
        outcome = next_level(
            design,
            jax.random.fold_in(key, len(levels)),
            jnp.asarray(points[chosen]),
            jnp.asarray(flat[chosen]),
            jnp.asarray(level),
            jnp.asarray(spread),
            jnp.asarray(log_scale),
        )
        u, values, accepted, final = (np.asarray(x) for x in outcome)
        log_scale = float(final)
        acceptance.append(float(np.mean(accepted)))
    last = float(np.mean(values > threshold))
    conditional.append(last)
    variations.append(squared_variation(values > threshold))
    estimate = math.prod(conditional)
    simulations = level_size + len(levels) * (level_size - seeds)
    quantile = float(scipy.stats.norm.ppf(0.5 + query.confidence / 2.0))
    if estimate > 0:
        variation = _correlated(variations)
        width = quantile * math.sqrt(math.log1p(variation))
        lower, upper = estimate * math.exp(-width), min(1.0, estimate * math.exp(width))
        size = (1.0 - estimate) / (estimate * variation) if variation > 0 else float(simulations)
    else:
        # No failure at the last level: P(failure) <= P(metric > the last level), bounded above
        # by that product's own approximate interval.
        variation = math.inf
        reach = math.prod(conditional[:-1])
        width = quantile * math.sqrt(math.log1p(_correlated(variations[:-1])))
        lower, upper, size = 0.0, min(1.0, reach * math.exp(width)), math.nan
    return query.result(
        "subset",
        estimate=estimate,
        lower=lower,
        upper=upper,
        exact=False,
        simulations=simulations,
        failures=None,
        effective_sample_size=size,
        coefficient_of_variation=math.sqrt(variation),
        levels=tuple(levels),
        conditional=tuple(conditional),
        acceptance=tuple(acceptance),
        reached=last > 0,
    )


def _correlated(variations: list[float]) -> float:
    """The squared coefficient of variation of a product of levels' fractions whose squared
    coefficients are `variations`, taken fully correlated: (Σ δ_i)², Au and Beck's upper end."""
    return sum(math.sqrt(v) for v in variations) ** 2


def squared_variation(indicator: np.ndarray) -> float:
    """Au and Beck's squared coefficient of variation of one level's fraction of indicators.

    `indicator` holds, for `chains` Markov chains of `states` states each, whether each state
    is above the next level. With P the fraction and N the number of states,
    δ² = (1 - P) / (N P) (1 + γ), where γ = 2 Σ_k (1 - k / states) ρ(k) sums the indicators'
    correlation at lag k along the chains (Au and Beck 2001, eqs. 19-27). γ is taken at least 0
    (a negative estimate would claim chains better than independent draws). Independent draws
    are one state per chain (γ = 0, the binomial variance).

    Example:
        >>> round(squared_variation(np.array([[True], [False], [False], [False]])), 4)
        0.75
        >>> chains = np.array([[True, True], [False, False]])  # each chain agrees with itself
        >>> float(squared_variation(chains))
        0.5
    """
    chains, states = indicator.shape
    count = chains * states
    fraction = float(np.mean(indicator))
    if fraction == 0.0:
        return math.inf
    spread = fraction * (1.0 - fraction)
    gamma = 0.0
    if spread > 0:
        x = indicator.astype(np.float64)
        for lag in range(1, states):
            joint = np.sum(x[:, :-lag] * x[:, lag:]) / (count - lag * chains)
            gamma += 2.0 * (1.0 - lag / states) * (joint - fraction**2) / spread
    return float((1.0 - fraction) / (count * fraction) * (1.0 + max(gamma, 0.0)))


def _groups(seeds: int) -> int:
    """The groups a level's `seeds` chains run in: the largest divisor of `seeds` up to
    `GROUPS`, so that every group has as many chains."""
    return max(g for g in range(1, min(GROUPS, seeds) + 1) if seeds % g == 0)


@functools.lru_cache(maxsize=8)
def _compiled_levels(
    problem: DesignProblem, metric: str, seeds: int, steps: int, adapt: bool
) -> tuple:
    """The first level's draws and a later level's chains, each compiled once for a problem,
    a metric, a level's shape and whether λ adapts (kept for the last few, so a second
    threshold or key does not compile again)."""
    # BlackJAX is imported here, not with assay: importing it starts JAX's backend, after
    # which XLA_FLAGS (the command's host devices and fusion flags) are ignored.
    import blackjax

    space = standard_normal_space(problem, "subset")
    function = problem.metric(metric)
    size = seeds * steps
    groups = _groups(seeds)

    def value(design: Design, u: jax.Array) -> jax.Array:
        return jnp.asarray(function(problem.simulate(design, space.exogenous(u))))

    @jax.jit
    def first_level(design: Design, level_key: Key) -> tuple[jax.Array, jax.Array]:
        u = jax.vmap(space.vector)(problem.sample_exogenous(level_key, size))
        return u, jax.vmap(value, in_axes=(None, 0))(design, u)

    @jax.jit
    def next_level(
        design: Design,
        level_key: Key,
        starts: jax.Array,
        start_values: jax.Array,
        level: jax.Array,
        spread: jax.Array,
        log_scale: jax.Array,
    ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        def log_density(position: tuple[jax.Array, jax.Array]) -> jax.Array:
            u, metric_value = position
            prior = space.log_weight(u) - 0.5 * jnp.sum(u**2)
            return jnp.where(metric_value > level, prior, -jnp.inf)

        def group(carry: tuple[jax.Array, jax.Array], inputs: tuple) -> tuple[tuple, tuple]:
            log_scale, number = carry
            group_key, group_starts, group_values = inputs
            sigma = jnp.minimum(1.0, jnp.exp(log_scale) * spread)
            rho = jnp.sqrt(1.0 - sigma**2)

            def propose(step_key: Key, position: tuple[jax.Array, jax.Array]) -> tuple:
                moved = rho * position[0] + sigma * jax.random.normal(step_key, position[0].shape)
                return moved, value(design, moved)

            def proposal_log_density(start: Any, end: Any) -> jax.Array:
                mean = rho * start.position[0]
                return jnp.sum(jax.scipy.stats.norm.logpdf(end.position[0], mean, sigma))

            sampler = blackjax.rmh(log_density, propose, proposal_log_density)

            def chain(chain_key: Key, u: jax.Array, u_value: jax.Array) -> tuple:
                def step(state: Any, step_key: Key) -> tuple[Any, Any]:
                    state, info = sampler.step(step_key, state)
                    return state, (state.position, info.is_accepted)

                keys = jax.random.split(chain_key, steps - 1)
                visited: Any = jax.lax.scan(step, sampler.init((u, u_value)), keys)[1]
                (us, values), accepted = visited
                return (
                    jnp.concatenate([u[None], us]),
                    jnp.concatenate([u_value[None], values]),
                    jnp.mean(accepted.astype(jnp.result_type(float))),
                )

            chain_keys = jax.random.split(group_key, group_starts.shape[0])
            us, values, accepted = jax.vmap(chain)(chain_keys, group_starts, group_values)
            if adapt:
                log_scale = log_scale + (jnp.mean(accepted) - TARGET_ACCEPTANCE) / jnp.sqrt(number)
            return (log_scale, number + 1.0), (us, values, accepted)

        per = seeds // groups
        inputs = (
            jax.random.split(level_key, groups),
            starts.reshape(groups, per, -1),
            start_values.reshape(groups, per),
        )
        carry = (log_scale, jnp.ones((), jnp.result_type(float)))
        (final, _), (us, values, accepted) = jax.lax.scan(group, carry, inputs)
        return (
            us.reshape(seeds, steps, -1),
            values.reshape(seeds, steps),
            accepted.reshape(seeds),
            final,
        )

    return first_level, next_level
