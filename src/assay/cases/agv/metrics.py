"""What an AGV run is scored by: the paper's cost, the certified metric and the signals an STL
requirement reads, each a function of one run's `AGVTrace`."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from assay.cases.agv.model import GOAL, OBSTACLE_RADIUS, OBSTACLES, AGVTrace

__all__ = ["cost", "max_estimation_error", "signals"]


def cost(trace: AGVTrace) -> Float[Array, ""]:
    """The paper's cost: 100·mean(q - q̂)^2 + mean q^2 + 0.1·mean V + 0.1·max V.

    As in the code that produced the paper's numbers, the means of the squared terms run over
    time and over the components of q = [x, y, θ] (so they are the time means of |q - q̂|^2 / 3
    and |q|^2 / 3), and every mean runs over all `STEPS + 1` trace entries, t = 0 included.
    With these choices the "paper" variant reproduces the logged mean costs (3.94 initial,
    3.145 optimized, variance 0.116) within sampling error; the paper's Table I writes the
    squared norms and a sum from t = 1.

    Example:
        >>> import jax
        >>> from assay.cases.agv import problem, simulate
        >>> p = problem()
        >>> phi = jax.tree.map(lambda x: x[0], p.sample_exogenous(jax.random.key(0), 1))
        >>> float(cost(simulate(p.design, phi))) > 0
        True
    """
    error = trace.states - trace.estimates
    estimation = jnp.mean(error * error)
    goal = jnp.mean(trace.states * trace.states)
    return 100.0 * estimation + goal + 0.1 * jnp.mean(trace.values) + 0.1 * jnp.max(trace.values)


def max_estimation_error(trace: AGVTrace) -> Float[Array, ""]:
    """The largest xy estimation error |p_t - p̂_t| over the run (metres).

    Example:
        >>> import jax
        >>> from assay.cases.agv import problem, simulate
        >>> p = problem()
        >>> phi = jax.tree.map(lambda x: x[0], p.sample_exogenous(jax.random.key(0), 1))
        >>> float(max_estimation_error(simulate(p.design, phi))) >= 0
        True
    """
    error = trace.states[:, :2] - trace.estimates[:, :2]
    return jnp.sqrt(jnp.max(jnp.sum(error * error, axis=-1)))


def signals(trace: AGVTrace) -> dict[str, Float[Array, " T+1"]]:
    """The signals a requirement on an AGV run reads (`assay.stl`), one sample per time step DT.

    - `goal_distance`: |p_t - goal| (m);
    - `clearance`: the distance from p_t to the nearest obstacle disc's edge (m; < 0 inside one);
    - `estimation_error`: |p_t - p̂_t|, the xy error of the EKF's estimate (m).

    Example:
        >>> import jax
        >>> from assay.cases.agv import problem, simulate
        >>> p = problem()
        >>> phi = jax.tree.map(lambda x: x[0], p.sample_exogenous(jax.random.key(0), 1))
        >>> sorted(signals(simulate(p.design, phi)))
        ['clearance', 'estimation_error', 'goal_distance']
    """
    position = trace.states[:, :2]
    centres = jnp.asarray(OBSTACLES, position.dtype)
    to_centres = jnp.linalg.norm(position[:, None, :] - centres[None], axis=-1)
    return {
        "goal_distance": jnp.linalg.norm(
            position - jnp.asarray(GOAL, position.dtype)[None], axis=-1
        ),
        "clearance": jnp.min(to_centres, axis=-1) - OBSTACLE_RADIUS,
        "estimation_error": jnp.linalg.norm(position - trace.estimates[:, :2], axis=-1),
    }
