"""`falsify`: Markov chains that end on failures still likely under the prior.

The chains move in standardized unconstrained coordinates x: each exogenous name mapped to the
real line by `assay.failure.unconstrained`, each coordinate then centred and scaled by the
`pilot` prior draws of a first batch. They target the prior tilted towards failure,

    log p(x) - tau * softplus((threshold - metric(x)) / s),

with log p the prior's log density including the log-Jacobian of the maps. Far below the
threshold the tilt is an exponential one of strength tau / s on the metric; above it, it fades.
At tau = 1 the target is the prior times sigmoid((metric - threshold) / s): the prior
conditioned on failure, with its edge smoothed over a width s. The default s is 0.05 times the
metric's standard deviation over the pilot draws.

Tempering: tau rises geometrically from tau / 20 to tau over `stages` stages of equal length
(the first `tempering` fraction of the steps), each stage a fixed target; a chain's state is
re-evaluated (one simulation) when a stage begins. The chains share one step size, which adapts
during tempering towards a target acceptance probability (Robbins-Monro on the log step size,
gain 0.5: log h += 0.5 (the chains' mean acceptance probability - target), after each step);
the quench, the remaining steps, runs at tau with the step size fixed at its geometric mean
over the last tempering stage. Only the quench's states are kept. Kernels: BlackJAX's MALA and
HMC with the exact gradient of the log density through the simulator, and random-walk
Metropolis (RMH) without it.

BlackJAX's states carry the log density but not the metric, so a quench state is a candidate
failure when its tilt says so (softplus at most log 2, with a rounding margin), and the
distinct candidates are simulated once more, chains at a time, for their metric values;
those runs are counted in `simulations` too.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from assay._batch import check_key
from assay._types import Design, Key
from assay.failure._checks import (
    check_design,
    check_finite,
    finite_number,
    positive,
    positive_integer,
)
from assay.failure._tilted_chains import (
    compiled_blocks,
    compiled_chains,
    compiled_draws,
)
from assay.failure.modes import FailureMode, FailureModes, leader_clusters, split_rhat
from assay.failure.unconstrained import UnconstrainedSpace, unconstrained_space
from assay.problem import DesignProblem

__all__ = ["METHODS", "falsify"]

METHODS = ("mala", "hmc", "rmh", "random")
"""The methods of `falsify`."""

_SHARPNESS = 0.05
"""The default softplus width s over the metric's standard deviation on the pilot draws."""

_OPENING = 20.0
"""Tempering starts at tau / _OPENING."""

_MCMC_OPTIONS = ("tempering", "stages", "tau", "scale", "step_size")
"""The options of the Markov chain methods, which `"random"` refuses."""


def falsify(
    problem: DesignProblem,
    design: Design,
    *,
    key: Key,
    metric: str,
    threshold: float,
    method: str = "mala",
    chains: int = 32,
    steps: int = 400,
    pilot: int | None = None,
    tempering: float | None = None,
    stages: int | None = None,
    tau: float | None = None,
    scale: float | None = None,
    step_size: float | None = None,
    integration_steps: int | None = None,
    radius: float | None = None,
) -> FailureModes:
    """Search the exogenous parameters for failures of `design` that are likely under the prior.

    A failure is a run whose `metric` is above `threshold`. `"mala"`, `"hmc"` and `"rmh"` run
    `chains` vmapped Markov chains of `steps` steps on the prior tilted towards failure, with
    a tempering schedule and a final quench (the module docstring of `assay.failure.falsify`
    and docs/failure.md give the target, the schedule and the step-size adaptation); the
    quench's distinct failing states are the result's draws. `"random"` draws `chains * steps`
    plain prior draws after the pilot and keeps the failing ones: the reference a search should
    beat in failures found per simulation. Every method first draws `pilot` prior draws from
    `jax.random.fold_in(key, 0)`: they set the standardization (and for the chains the scale
    and their starting points, the first `chains` draws). The failing draws are clustered
    into distinct `modes` (`assay.failure.modes.leader_clusters`).

    Args:
        problem: the design problem; every varying exogenous name needs a continuous support.
        design: the design to simulate (a pytree like `problem.design`, inside its bounds).
        key: the random key (assay never defaults one).
        metric: `"cost"` or a name in `problem.metrics`.
        threshold: a failure is a run whose metric is above this finite number.
        method: `"mala"`, `"hmc"`, `"rmh"` or `"random"`.
        chains: the chains (for `"random"`: draws per block).
        steps: each chain's steps, tempering and quench (for `"random"`: blocks of draws).
        pilot: the first batch of prior draws (default max(256, chains); at least `chains`).
        tempering: the fraction of the steps spent tempering, in [0, 1) (default 0.5).
        stages: tempering stages, each at one tau (default 8; at most the tempering steps).
        tau: the tilt's strength in the quench (default 1).
        scale: the softplus width s, in the metric's units (default 0.05 times the metric's
            standard deviation over the pilot draws).
        step_size: the chains' first step size in standardized coordinates (default 0.5
            for MALA, 0.25 for HMC, 2.38 / sqrt(d) for RMH).
        integration_steps: `"hmc"` only: leapfrog steps per HMC step (default 8), each one
            gradient evaluation.
        radius: the clustering radius in standardized unconstrained coordinates (default
            sqrt(d) + 2: a standard normal draw in d coordinates is farther than that from its
            centre with probability about 0.003 for d = 2, less for larger d).

    Returns:
        The failing draws, their values and prior densities, the chains' diagnostics and the
        distinct failure modes.

    Raises:
        ValueError: an argument is invalid (the message says which and what to pass), an
            option belongs to another method, an exogenous name has no continuous support, or
            a pilot draw's metric is not finite.

    Example:
        >>> result = assay.falsify(toy_problem, toy_problem.design, key=jax.random.key(0),
        ...                        metric="cost", threshold=3.0, chains=4, steps=40, pilot=64)
        >>> bool(result.failures > 0), bool(np.all(result.values > 3.0))
        (True, True)
    """
    check_key(key)
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {list(METHODS)}")
    chosen = {
        "tempering": tempering,
        "stages": stages,
        "tau": tau,
        "scale": scale,
        "step_size": step_size,
    }
    given = [name for name in _MCMC_OPTIONS if chosen[name] is not None]
    if method == "random" and given:
        raise ValueError(
            f"{', '.join(given)} {'is an option' if len(given) == 1 else 'are options'} of the "
            "Markov chain methods ('mala', 'hmc', 'rmh'), not of method='random'; leave it out"
        )
    if method != "hmc" and integration_steps is not None:
        raise ValueError(
            f"integration_steps is an option of method='hmc', not of method={method!r}; leave "
            "it out or pass method='hmc'"
        )
    if not isinstance(metric, str):
        raise ValueError(f"metric must be a metric's name, got {metric!r}")
    problem.metric(metric)
    threshold = finite_number(threshold, "threshold", "a failure is a run above it")
    check_design(problem, design)
    chains = positive_integer(chains, "chains")
    steps = positive_integer(steps, "steps")
    pilot = positive_integer(max(256, chains) if pilot is None else pilot, "pilot")
    if pilot < chains:
        raise ValueError(
            f"pilot must be at least chains (the chains start at the first pilot draws), got "
            f"pilot={pilot} and chains={chains}; pass pilot={chains} or more"
        )
    if radius is not None:
        radius = positive(radius, "radius", "a distance in standardized coordinates")
    try:
        space = unconstrained_space(problem, method)
    except ValueError as error:
        raise ValueError(
            str(error).replace(
                "use method='mc'", "count failures with assay.failure_probability(method='mc')"
            )
        ) from None
    radius = math.sqrt(space.size) + 2.0 if radius is None else radius
    fraction = finite_number(0.5 if tempering is None else tempering, "tempering", "a fraction")
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"tempering must be in [0, 1), e.g. 0.5; got {fraction!r}")
    tempered = round(fraction * steps) if method != "random" else 0
    count = positive_integer(8 if stages is None else stages, "stages") if tempered else 1
    if tempered and count > tempered:
        raise ValueError(
            f"stages={count} is more than the {tempered} tempering steps (tempering * steps); "
            f"pass stages={tempered} or fewer, or more steps"
        )
    if method != "random" and tempered >= steps:
        raise ValueError(
            f"tempering={fraction!r} leaves no quench step of the {steps} steps; pass a smaller "
            "tempering fraction or more steps"
        )
    final = positive(1.0 if tau is None else tau, "tau", "the tilt's strength")
    width = None if scale is None else positive(scale, "scale", "a width in the metric's units")
    leapfrogs = 1
    if method == "hmc":
        leapfrogs = positive_integer(
            8 if integration_steps is None else integration_steps, "integration_steps"
        )
    first = {"mala": 0.5, "hmc": 0.25}.get(method, 2.38 / math.sqrt(space.size))
    first = first if step_size is None else positive(step_size, "step_size", "a step")
    draw, evaluate, log_prior = compiled_draws(problem, metric, pilot, chains)
    z, values = (np.asarray(x) for x in draw(design, jax.random.fold_in(key, 0)))
    check_finite(values, metric, "the pilot draws (drawn from jax.random.fold_in(key, 0))")
    center = z.mean(axis=0)
    spread = z.std(axis=0)
    spread = np.where(spread > 0, spread, 1.0)
    if method == "random":
        return _random(
            problem,
            design,
            key,
            metric,
            threshold,
            space,
            chains,
            steps,
            pilot,
            radius,
            (z, values, center, spread),
            (evaluate, log_prior),
        )
    if width is None:
        deviation = float(np.std(values))
        if deviation == 0.0:
            raise ValueError(
                f"metric {metric!r} is the same on all {pilot} pilot draws, so the default "
                "scale (0.05 times its standard deviation) is 0; pass scale, a width in the "
                "metric's units"
            )
        width = _SHARPNESS * deviation
    per_stage = tempered // count
    quench = steps - per_stage * count
    taus = final * _OPENING ** (np.linspace(-1.0, 0.0, count) if tempered else np.zeros(1))
    run = compiled_chains(problem, metric, method, chains, per_stage, quench, leapfrogs)
    outcome = run(
        design,
        jax.random.fold_in(key, 1),
        jnp.asarray(threshold),
        jnp.asarray(width),
        jnp.asarray(taus),
        jnp.asarray(center),
        jnp.asarray(spread),
        jnp.asarray((z[:chains] - center) / spread),
        jnp.asarray(first),
    )
    positions, densities, priors, accepted, acceptance, sizes = (np.asarray(x) for x in outcome)
    # The tilt at a state, from its log density and prior: softplus((t - m) / s) <= log 2 is
    # metric >= threshold, up to the rounding of the difference.
    tilt = (priors - densities) / final
    margin = 1e-9 * (1.0 + np.abs(densities)) / final
    candidate = np.isfinite(densities) & (tilt <= math.log(2.0) + margin)
    rows = np.unique(positions[candidate], axis=0)
    found = center + spread * rows
    found_values, evaluated = _evaluate_rows(evaluate, design, found, chains)
    failing = found_values > threshold
    # Each chain: one evaluation when each stage begins (or once, untempered), then one per
    # step (one per leapfrog step for HMC).
    simulations = pilot + chains * (count + (per_stage * count + quench) * leapfrogs) + evaluated
    return _result(
        problem,
        method,
        metric,
        threshold,
        space,
        found[failing],
        found_values[failing],
        log_prior,
        center,
        spread,
        radius,
        simulations,
        chains,
        steps,
        diagnostics=(
            np.where(np.isfinite(acceptance), acceptance, 0.0).mean(axis=1),
            accepted.mean(axis=1),
            split_rhat(np.where(np.isfinite(densities), densities, np.nan)),
        ),
        scale=width,
        tau=final,
        step_size=float(sizes),
    )


def _evaluate_rows(
    evaluate: Callable, design: Design, rows: np.ndarray, chunk: int
) -> tuple[np.ndarray, int]:
    """The metric of each unconstrained row, `chunk` rows at a time (the last chunk padded with
    copies of its first row), and the simulations that took, padding included."""
    values = []
    for start in range(0, len(rows), chunk):
        part = rows[start : start + chunk]
        padded = np.concatenate([part, np.repeat(part[:1], chunk - len(part), axis=0)])
        values.append(np.asarray(evaluate(design, jnp.asarray(padded)))[: len(part)])
    evaluated = -(-len(rows) // chunk) * chunk
    return (np.concatenate(values) if values else np.zeros(0)), evaluated


def _random(
    problem: DesignProblem,
    design: Design,
    key: Key,
    metric: str,
    threshold: float,
    space: UnconstrainedSpace,
    chains: int,
    steps: int,
    pilot: int,
    radius: float,
    first: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    functions: tuple[Callable, Callable],
) -> FailureModes:
    """`method="random"`: the failing draws among the pilot and `steps` blocks of `chains`
    prior draws, block `b` from `fold_in(fold_in(key, 1), b)`."""
    z, values, center, spread = first
    blocks = compiled_blocks(problem, metric, chains, steps)
    more_z, more_values = (np.asarray(x) for x in blocks(design, jax.random.fold_in(key, 1)))
    check_finite(
        more_values,
        metric,
        "(block, draw) of the blocks drawn from fold_in(fold_in(key, 1), block)",
    )
    every_z = np.concatenate([z, more_z.reshape(-1, space.size)])
    every_value = np.concatenate([values, more_values.reshape(-1)])
    failing = every_value > threshold
    empty = np.zeros(0)
    return _result(
        problem,
        "random",
        metric,
        threshold,
        space,
        every_z[failing],
        every_value[failing],
        functions[1],
        center,
        spread,
        radius,
        pilot + chains * steps,
        chains,
        steps,
        diagnostics=(empty, empty, empty),
        scale=math.nan,
        tau=math.nan,
        step_size=math.nan,
    )


def _result(
    problem: DesignProblem,
    method: str,
    metric: str,
    threshold: float,
    space: UnconstrainedSpace,
    z: np.ndarray,
    values: np.ndarray,
    log_prior: Callable,
    center: np.ndarray,
    spread: np.ndarray,
    radius: float,
    simulations: int,
    chains: int,
    steps: int,
    *,
    diagnostics: tuple[np.ndarray, np.ndarray, np.ndarray],
    step_size: float,
    scale: float,
    tau: float,
) -> FailureModes:
    """The `FailureModes` of the failing unconstrained rows `z`, clustered into modes."""
    if len(z):
        rows = jnp.asarray(z)
        exogenous = {k: np.asarray(v) for k, v in jax.vmap(space.exogenous)(rows).items()}
        priors = np.asarray(log_prior(rows))
    else:
        shapes = jax.eval_shape(space.exogenous, jnp.zeros(space.size))
        exogenous = {k: np.zeros((0, *v.shape)) for k, v in shapes.items()}
        priors = np.zeros(0)
    labels, leaders = leader_clusters((z - center) / spread, priors, radius)
    weights = np.exp(priors - priors.max()) if len(z) else priors
    masses = np.array([weights[labels == k].sum() for k in range(len(leaders))]) / max(
        float(weights.sum()), np.finfo(float).tiny
    )
    order = np.argsort(-masses, kind="stable")
    relabel = np.empty(len(order), np.int64)
    relabel[order] = np.arange(len(order))
    modes = tuple(
        FailureMode(
            representative={k: v[leaders[k_]] for k, v in exogenous.items()},
            index=int(leaders[k_]),
            value=float(values[leaders[k_]]),
            log_prior=float(priors[leaders[k_]]),
            size=int(np.sum(labels == k_)),
            mass=float(masses[k_]),
        )
        for k_ in order
    )
    acceptance, moved, rhat = diagnostics
    return FailureModes(
        method=method,
        metric=metric,
        threshold=threshold,
        failures=len(z),
        exogenous=exogenous,
        values=values,
        log_prior=priors,
        labels=relabel[labels] if len(z) else labels,
        modes=modes,
        simulations=int(simulations),
        chains=chains,
        steps=steps,
        acceptance=acceptance,
        moved=moved,
        split_rhat=rhat,
        step_size=step_size,
        scale=scale,
        tau=tau,
        radius=radius,
    )
