"""The compiled pieces of `assay.failure.falsify`: the metric over standardized unconstrained
coordinates, the pilot and random draws, and the tempered chains with their step-size
adaptation (BlackJAX's MALA, HMC and RMH kernels). Each is compiled once per problem, metric,
method and shape, and kept for the last few.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from assay._types import Design, Key
from assay.failure.unconstrained import UnconstrainedSpace, unconstrained_space
from assay.problem import DesignProblem

__all__ = ["TARGET_ACCEPTANCE", "compiled_blocks", "compiled_chains", "compiled_draws"]

TARGET_ACCEPTANCE = {"mala": 0.574, "hmc": 0.65, "rmh": 0.234}
"""The optimal acceptance rates on Gaussian targets (Roberts and Rosenthal; Beskos et al.)."""

_GAIN = 0.5
"""The Robbins-Monro gain of the log step size during tempering."""


def _value_function(problem: DesignProblem, metric: str, space: UnconstrainedSpace) -> Callable:
    """The metric of one unconstrained vector."""
    function = problem.metric(metric)

    def value(design: Design, z: jax.Array) -> jax.Array:
        return jnp.asarray(function(problem.simulate(design, space.exogenous(z))))

    return value


@functools.lru_cache(maxsize=8)
def compiled_draws(problem: DesignProblem, metric: str, pilot: int, chunk: int) -> tuple:
    """The pilot's draws, the metric of `chunk` unconstrained rows, and the log prior density of
    rows in the problem's own coordinates, each compiled once per problem, metric and shape."""
    space = unconstrained_space(problem, "falsify")
    value = _value_function(problem, metric, space)

    @jax.jit
    def draw(design: Design, pilot_key: Key) -> tuple[jax.Array, jax.Array]:
        z = jax.vmap(space.vector)(problem.sample_exogenous(pilot_key, pilot))
        return z, jax.vmap(value, in_axes=(None, 0))(design, z)

    @jax.jit
    def evaluate(design: Design, rows: jax.Array) -> jax.Array:
        return jax.vmap(value, in_axes=(None, 0))(design, rows)

    def one_prior(z: jax.Array) -> jax.Array:
        phi = space.exogenous(z)
        total = jnp.zeros((), jnp.result_type(float))
        # numpyro broadcasts parameters by rank promotion (as in assay._batch).
        with jax.numpy_rank_promotion("allow"):
            for name, law in space.distributions.items():
                total = total + jnp.sum(law.log_prob(phi[name]))
        return total

    return draw, evaluate, jax.jit(jax.vmap(one_prior))


@functools.lru_cache(maxsize=8)
def compiled_blocks(problem: DesignProblem, metric: str, chains: int, steps: int) -> Callable:
    """`steps` blocks of `chains` prior draws and their metric values, compiled once."""
    space = unconstrained_space(problem, "random")
    value = _value_function(problem, metric, space)

    @jax.jit
    def blocks(design: Design, blocks_key: Key) -> tuple[jax.Array, jax.Array]:
        def block(index: jax.Array) -> tuple[jax.Array, jax.Array]:
            draws = problem.sample_exogenous(jax.random.fold_in(blocks_key, index), chains)
            z = jax.vmap(space.vector)(draws)
            return z, jax.vmap(value, in_axes=(None, 0))(design, z)

        return jax.lax.map(block, jnp.arange(steps))

    return blocks


@functools.lru_cache(maxsize=8)
def compiled_chains(
    problem: DesignProblem,
    metric: str,
    method: str,
    chains: int,
    per_stage: int,
    quench: int,
    leapfrogs: int,
) -> Callable:
    """The vmapped chains of one method, tempering then quench, compiled once per problem,
    metric, method and shape (kept for the last few)."""
    # BlackJAX is imported here, not with assay: importing it starts JAX's backend, after
    # which XLA_FLAGS (the command's host devices and fusion flags) are ignored.
    import blackjax

    space = unconstrained_space(problem, method)
    value = _value_function(problem, metric, space)
    wanted = TARGET_ACCEPTANCE[method]
    init: Callable = getattr(blackjax, method).init
    kernel: Callable = getattr(blackjax, method).build_kernel()

    def move(step_key: Key, state: Any, density: Callable, size: jax.Array) -> tuple:
        if method == "mala":
            return kernel(step_key, state, density, size)
        if method == "hmc":
            return kernel(step_key, state, density, size, jnp.ones(space.size), leapfrogs)

        def propose(proposal_key: Key, x: jax.Array) -> jax.Array:
            return x + size * jax.random.normal(proposal_key, x.shape)

        return kernel(step_key, state, density, propose)

    @jax.jit
    def run(
        design: Design,
        run_key: Key,
        threshold: jax.Array,
        scale: jax.Array,
        taus: jax.Array,
        center: jax.Array,
        spread: jax.Array,
        starts: jax.Array,
        first_step: jax.Array,
    ) -> tuple[jax.Array, ...]:
        def prior(x: jax.Array) -> jax.Array:
            return space.log_density(center + spread * x)

        def tilted(tau: jax.Array) -> Callable:
            def density(x: jax.Array) -> jax.Array:
                excess = (threshold - value(design, center + spread * x)) / scale
                out = prior(x) - tau * jax.nn.softplus(excess)
                return jnp.where(jnp.isnan(out), -jnp.inf, out)

            return density

        def stage(carry: tuple, inputs: tuple) -> tuple:
            states, log_size = carry
            tau, stage_key = inputs
            density = tilted(tau)
            states = jax.vmap(init, in_axes=(0, None))(states.position, density)

            def step(carry: tuple, step_key: Key) -> tuple:
                states, log_size = carry
                keys = jax.random.split(step_key, chains)
                states, info = jax.vmap(move, in_axes=(0, 0, None, None))(
                    keys, states, density, jnp.exp(log_size)
                )
                rates = jnp.where(jnp.isfinite(info.acceptance_rate), info.acceptance_rate, 0)
                log_size = log_size + _GAIN * (jnp.mean(rates) - wanted)
                return (states, log_size), log_size

            return jax.lax.scan(step, (states, log_size), jax.random.split(stage_key, per_stage))

        tempering_key, quench_key = jax.random.split(run_key)
        if per_stage:
            carry = (jax.vmap(init, in_axes=(0, None))(starts, prior), jnp.log(first_step))
            keys = jax.random.split(tempering_key, taus.shape[0])
            history: Any
            (states, _), history = jax.lax.scan(stage, carry, (taus, keys))
            size = jnp.exp(jnp.mean(history[-1]))
        else:
            states = jax.vmap(init, in_axes=(0, None))(starts, tilted(taus[-1]))
            size = first_step
        density = tilted(taus[-1])

        def quench_step(states: Any, step_key: Key) -> tuple:
            keys = jax.random.split(step_key, chains)
            states, info = jax.vmap(move, in_axes=(0, 0, None, None))(keys, states, density, size)
            return states, (
                states.position,
                states.logdensity,
                info.is_accepted,
                info.acceptance_rate,
            )

        visited: Any = jax.lax.scan(quench_step, states, jax.random.split(quench_key, quench))[1]
        positions, densities, accepted, rates = (jnp.swapaxes(x, 0, 1) for x in visited)
        priors = jax.vmap(jax.vmap(prior))(positions)
        return positions, densities, priors, accepted, rates, size

    return run
