"""Importance sampling with a cross-entropy Gaussian mixture and a defensive prior component.

P(metric > t) = E_q[w(u) 1{metric(u) > t}], w = p / q, for any proposal q that covers the
failure region. Both stages work in the standard-normal coordinates u of
`assay.failure.standard_normal`, where the prior p is N(0, I) for names with an invertible law;
a name without one keeps unconstrained coordinates, and p there is N(0, I) times its
`log_weight` (its density with the log-Jacobian of its map over the standard normal one), so
such names are sampled and weighed with their right density, not refused.

**Fitting** (the cross-entropy method, Rubinstein 1997; with Gaussian mixtures as in Kurtz
and Song 2013). Level i draws `fit_size` points from the current proposal (the prior at first),
from `jax.random.fold_in(fold_in(key, 0), i)`. Its level is the `p0`-quantile from the top of
their metric values, or the threshold once that is below it. The points above the level,
weighed by p / q (so that they stand for the prior conditioned on exceeding the level), are
split into clusters by greedy leader clustering (the likeliest point under the prior not yet
taken leads and takes every free point within sqrt(d) + 2 of it, as `assay.falsify` finds its
modes; at most `components` clusters, then the rest join the nearest; a cluster of fewer than
d + 2 points joins the nearest larger one). Each cluster gives one Gaussian, so one per
failure mode when the modes are apart: its weighted mean and covariance, the covariance's
eigenvalues raised to at least 1, and a mixture weight proportional to its weights' sum. The
fitting stops at the first level that reaches the threshold, after `max_levels` levels, or
before it would use more than half of `simulations`.

The raised eigenvalues keep each Gaussian no narrower than the prior N(0, I) in any
direction, so that p / g stays bounded in its tails. The draws above a level follow a
truncated law, and a Gaussian fitted to them is narrower across the boundary than the prior's
tail beyond it, so far failures (rare under that Gaussian, not under the prior) would carry
weights up to 1 / α. On a half-space the fitted Gaussian is then the classical mean shift to
the likeliest failure. On the two-normal problem at p = 1e-5, the fitted covariances without
the floor (0.01 added to the diagonal instead) left the 95% interval holding the truth for 15
keys of 20, with the mean estimate 2% low.

**The defensive component** (Hesterberg 1995). Every proposal, in the fitting and the
estimate, is q = α p + (1 - α) g, with g the fitted mixture and α = `defensive` (0.1 by
default): with probability α a draw comes from the prior itself. Then w = p / q <= 1 / α
everywhere, so the weights are bounded and the estimator's variance is finite (at most
p / α - p²), whatever the fitted Gaussians miss: a Gaussian mixture alone has light tails,
and where the prior has mass that g does not cover p / g is unbounded, which can give an
infinite variance that no sample reveals. The price is at most a fraction α of the draws.

**Estimate.** The rest of `simulations` (the fitting's runs are counted in it) are drawn from
the final proposal in blocks of `BLOCK`, block b from `jax.random.fold_in(fold_in(key, 1), b)`,
a stream separate from the fitting's, `chunk_size` runs at a time; the estimate is the mean of
w 1{metric > t} over them, which is unbiased for any proposal. Its interval is the normal one,
estimate ± z s / sqrt(n) with s the sample standard deviation of the weighted indicators,
clipped to [0, 1]: asymptotic, it holds at its nominal rate only when n is large enough for
the mean of the weights to be near normal. With no failing draw the estimate is 0 and the
interval [0, u / α], u the exact Clopper-Pearson upper end for the proposal's failure
probability (P(fail) = E_q[w 1{fail}] <= P_q(fail) / α).

**Effective sample size** (Kish): (Σ w)² / Σ w² over the failing draws of the estimate, the
number of equally weighted failures they are worth. Below `MIN_EFFECTIVE_SAMPLE_SIZE` the
estimate rests on a few large weights, and the normal interval, whose standard deviation comes
from those same few weights, can exclude the truth by many orders of magnitude (on the AGV's 363
coordinates it did, docs/failure.md). The interval is then Hoeffding's, estimate ± (1 / α)
sqrt(log(2 / (1 - confidence)) / (2 n)), clipped to [0, 1]: valid at any n, since every
summand lies in [0, 1 / α], and wide; and a warning is logged on the logger "assay.failure".
The effective sample size does not detect a failure mode the proposal missed altogether (that
mode's failures are then merely rare, each with a weight of at most 1 / α).
"""

from __future__ import annotations

import functools
import logging
import math

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats

from assay._types import Design, Key
from assay.certify.rules import clopper_pearson
from assay.failure._checks import check_finite
from assay.failure.monte_carlo import BLOCK, check_runs_finite
from assay.failure.query import FailureQuery, intermediate_level
from assay.failure.result import FailureProbability
from assay.failure.standard_normal import StandardNormalSpace, standard_normal_space
from assay.problem import DesignProblem

__all__ = ["MIN_EFFECTIVE_SAMPLE_SIZE", "importance_sampling"]

MIN_EFFECTIVE_SAMPLE_SIZE = 100.0
"""Below this effective sample size of the failing draws a warning is logged."""

_LOGGER = logging.getLogger("assay.failure")

_Mixture = tuple[np.ndarray, np.ndarray, np.ndarray]
"""A proposal: the Gaussians' means (K, d), Cholesky factors (K, d, d) and the log weights
(K + 1,) of the prior (first) and of each Gaussian (-inf for an unused one)."""


def importance_sampling(
    query: FailureQuery,
    *,
    simulations: int,
    chunk_size: int,
    fit_size: int,
    p0: float,
    max_levels: int,
    components: int,
    defensive: float,
) -> FailureProbability:
    """The probability that `metric` exceeds `threshold`, by importance sampling.

    Arguments are checked by `assay.failure_probability`, which calls this for `method="is"`:
    `simulations` is at least `2 * fit_size`, `chunk_size` a multiple of `BLOCK`, `p0` in
    (0, 0.5] and `defensive` in (0, 1).

    Raises:
        ValueError: a run's metric is not finite (the message says which stage and draw).

    Example:
        >>> query = FailureQuery(toy_problem, jnp.array([1.0]), jax.random.key(0), "cost",
        ...                      3.0, 0.95)
        >>> result = importance_sampling(
        ...     query, simulations=4000, chunk_size=1000, fit_size=500, p0=0.1, max_levels=5,
        ...     components=2, defensive=0.1)
        >>> abs(result.estimate / 0.00811 - 1) < 0.15  # P(a + b > 3), a ~ N(0, 1), b ~ U(0, 1)
        True
        >>> result.simulations, result.reached, result.levels[-1], result.failures
        (4000, True, 3.0, 1674)
    """
    problem, design, metric, threshold = query.problem, query.design, query.metric, query.threshold
    space = standard_normal_space(problem, "is")
    chunk = min(chunk_size, BLOCK * -(-simulations // BLOCK))
    fit_draws, estimate_chunk = _compiled(problem, metric, fit_size, chunk, components)
    fitting_key, sampling_key = jax.random.fold_in(query.key, 0), jax.random.fold_in(query.key, 1)
    mixture = _prior_only(space.size, components)
    levels: list[float] = []
    reached = False
    used = 0
    for level_number in range(min(max_levels, simulations // (2 * fit_size))):
        arrays = fit_draws(design, jax.random.fold_in(fitting_key, level_number), *mixture)
        u, values, log_prior, log_proposal = (np.asarray(x) for x in arrays)
        used += fit_size
        check_finite(
            values,
            metric,
            f"fitting level {level_number} (drawn from fold_in(fold_in(key, 0), {level_number}))",
        )
        level = intermediate_level(values, max(1, math.ceil(p0 * fit_size)))
        reached = level >= threshold
        level = threshold if reached else level
        above = values > level
        if not above.any():
            reached = False
            break  # the top values are tied: the level cannot rise
        levels.append(level)
        mixture = _fit_mixture(
            u[above],
            np.exp(log_prior[above] - log_proposal[above]),
            log_prior[above],
            components,
            defensive,
        )
        if reached:
            break
    runs = simulations - used
    blocks: list[np.ndarray] = []
    threshold_array = jnp.asarray(threshold, jnp.result_type(float))
    for start in range(0, -(-runs // BLOCK), chunk // BLOCK):
        sums, first_bad = estimate_chunk(
            design, sampling_key, jnp.asarray(start), jnp.asarray(runs), threshold_array, *mixture
        )
        check_runs_finite(
            int(first_bad), runs, metric, " of the estimate", "fold_in(fold_in(key, 1), {})"
        )
        blocks.extend(np.asarray(sums))
    # Summed exactly (fsum) over the blocks, so that the result does not depend on the chunks.
    weight_sum, square_sum, count = (math.fsum(column) for column in zip(*blocks, strict=True))
    failures = round(count)
    estimate = weight_sum / runs
    confidence = query.confidence
    quantile = float(scipy.stats.norm.ppf(0.5 + confidence / 2.0))
    if failures:
        variance = max(square_sum - runs * estimate**2, 0.0) / (runs - 1)
        spread = math.sqrt(variance / runs)
        lower, upper = (
            max(0.0, estimate - quantile * spread),
            min(1.0, estimate + quantile * spread),
        )
        effective = weight_sum**2 / square_sum
        variation = spread / estimate
        if effective < MIN_EFFECTIVE_SAMPLE_SIZE:
            # Too few weights carry the estimate for the normal interval: Hoeffding's, valid at
            # any sample size for summands in [0, 1 / defensive], the bound on the weights.
            half = math.sqrt(math.log(2.0 / (1.0 - confidence)) / (2.0 * runs)) / defensive
            lower, upper = max(0.0, estimate - half), min(1.0, estimate + half)
    else:
        lower, upper = 0.0, min(1.0, clopper_pearson(0, runs, confidence)[1] / defensive)
        effective, variation = 0.0, math.inf
    if effective < MIN_EFFECTIVE_SAMPLE_SIZE:
        _LOGGER.warning(
            "importance sampling of P(%s > %g): the effective sample size of the failing draws "
            "is %.1f (%d failures in %d runs), below %g, so the estimate is unreliable and the "
            "interval is Hoeffding's for weights of at most 1 / defensive (valid, but wide)%s; "
            "pass more simulations, a larger fit_size or max_levels, or use method='subset'",
            metric,
            threshold,
            effective,
            failures,
            runs,
            MIN_EFFECTIVE_SAMPLE_SIZE,
            "" if reached else " (the proposal's fitting did not reach the threshold)",
        )
    return query.result(
        "is",
        estimate=estimate,
        lower=lower,
        upper=upper,
        exact=False,
        simulations=simulations,
        failures=failures,
        effective_sample_size=effective,
        coefficient_of_variation=variation,
        levels=tuple(levels),
        reached=reached,
    )


def _prior_only(size: int, components: int) -> _Mixture:
    """The first proposal: the prior alone (every Gaussian unused)."""
    log_weights = np.full(components + 1, -np.inf)
    log_weights[0] = 0.0
    return (
        np.zeros((components, size)),
        np.broadcast_to(np.eye(size), (components, size, size)),
        log_weights,
    )


def _fit_mixture(
    points: np.ndarray,
    weights: np.ndarray,
    log_prior: np.ndarray,
    components: int,
    defensive: float,
) -> _Mixture:
    """The defensive mixture fitted to weighted `points` (one Gaussian per leader cluster)."""
    count, size = points.shape
    radius = math.sqrt(size) + 2.0
    labels = np.full(count, -1)
    leaders: list[int] = []
    for candidate in np.argsort(-log_prior, kind="stable"):
        if labels[candidate] >= 0:
            continue
        if len(leaders) == components:
            break
        near = (labels < 0) & (np.linalg.norm(points - points[candidate], axis=1) <= radius)
        labels[near] = len(leaders)
        leaders.append(int(candidate))
    centres = points[leaders]
    free = labels < 0
    if free.any():
        distances = np.linalg.norm(points[free, None, :] - centres[None], axis=2)
        labels[free] = np.argmin(distances, axis=1)
    sizes = np.bincount(labels, minlength=len(leaders))
    large = np.flatnonzero(sizes >= size + 2)
    if large.size == 0:
        labels[:] = 0
        large = np.array([0])
    else:
        small = ~np.isin(labels, large)
        if small.any():
            distances = np.linalg.norm(points[small, None, :] - centres[large][None], axis=2)
            labels[small] = large[np.argmin(distances, axis=1)]
    means = np.zeros((components, size))
    factors = np.broadcast_to(np.eye(size), (components, size, size)).copy()
    log_weights = np.full(components + 1, -np.inf)
    log_weights[0] = math.log(defensive)
    masses = np.array([np.sum(weights[labels == c]) for c in large])
    for slot, (cluster, mass) in enumerate(zip(large, masses, strict=True)):
        chosen = labels == cluster
        w = weights[chosen] / mass
        mean = w @ points[chosen]
        centred = points[chosen] - mean
        spread, axes = np.linalg.eigh((w[:, None] * centred).T @ centred)
        covariance = (axes * np.maximum(spread, 1.0)) @ axes.T
        means[slot] = mean
        factors[slot] = np.linalg.cholesky(0.5 * (covariance + covariance.T))
        log_weights[slot + 1] = math.log1p(-defensive) + math.log(mass / masses.sum())
    return means, factors, log_weights


@functools.lru_cache(maxsize=8)
def _compiled(
    problem: DesignProblem, metric: str, fit_size: int, chunk_size: int, components: int
) -> tuple:
    """The fitting's draws and the estimate's chunk, compiled once for a problem, a metric and
    the sizes (kept for the last few, so a second threshold or key does not compile again)."""
    space = standard_normal_space(problem, "is")
    function = problem.metric(metric)

    def draws(
        design: Design,
        draw_key: Key,
        n: int,
        means: jax.Array,
        factors: jax.Array,
        log_w: jax.Array,
    ) -> tuple[jax.Array, ...]:
        which_key, normal_key, prior_key = jax.random.split(draw_key, 3)
        which = jax.random.categorical(which_key, log_w, shape=(n,))
        gaussian = jnp.maximum(which - 1, 0)
        z = jax.random.normal(normal_key, (n, space.size))
        fitted = means[gaussian] + jnp.einsum("nij,nj->ni", factors[gaussian], z)
        prior = jax.vmap(space.vector)(problem.sample_exogenous(prior_key, n))
        u = jnp.where((which == 0)[:, None], prior, fitted)
        log_prior, log_proposal = jax.vmap(_log_densities, in_axes=(None, 0, None, None, None))(
            space, u, means, factors, log_w
        )
        values = jax.vmap(
            lambda x: jnp.asarray(function(problem.simulate(design, space.exogenous(x))))
        )(u)
        return u, values, log_prior, log_proposal

    @jax.jit
    def fit_draws(design: Design, draw_key: Key, *mixture: jax.Array) -> tuple[jax.Array, ...]:
        return draws(design, draw_key, fit_size, *mixture)

    per_chunk = chunk_size // BLOCK

    @jax.jit
    def estimate_chunk(
        design: Design,
        sampling_key: Key,
        start: jax.Array,
        runs: jax.Array,
        threshold: jax.Array,
        *mixture: jax.Array,
    ) -> tuple[jax.Array, jax.Array]:
        def block(index: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
            _, values, log_prior, log_proposal = draws(
                design, jax.random.fold_in(sampling_key, index), BLOCK, *mixture
            )
            return values, jnp.exp(log_prior - log_proposal), index * BLOCK + jnp.arange(BLOCK)

        values, weights, run = jax.vmap(block)(start + jnp.arange(per_chunk))
        counted = run < runs
        failing = counted & (values > threshold)
        weighted = jnp.where(failing, weights, 0.0)
        sums = jnp.stack(
            [
                jnp.sum(weighted, axis=1),
                jnp.sum(weighted**2, axis=1),
                jnp.sum(failing, axis=1).astype(weights.dtype),
            ],
            axis=1,
        )
        bad = counted & ~jnp.isfinite(values)
        return sums, jnp.min(jnp.where(bad, run, runs))

    return fit_draws, estimate_chunk


def _log_densities(
    space: StandardNormalSpace,
    u: jax.Array,
    means: jax.Array,
    factors: jax.Array,
    log_w: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """The prior's and the proposal's log densities at one point `u`."""
    log_prior = jnp.sum(jax.scipy.stats.norm.logpdf(u)) + space.log_weight(u)

    def gaussian(mean: jax.Array, factor: jax.Array) -> jax.Array:
        solved = jax.scipy.linalg.solve_triangular(factor, u - mean, lower=True)
        return (
            -0.5 * jnp.sum(solved**2)
            - jnp.sum(jnp.log(jnp.diag(factor)))
            - 0.5 * u.shape[0] * math.log(2.0 * math.pi)
        )

    log_gaussians = jax.vmap(gaussian)(means, factors)
    terms = jnp.concatenate([log_prior[None], log_gaussians])
    return log_prior, jax.scipy.special.logsumexp(log_w + terms)
