"""Discrete-time Dubins (unicycle) dynamics with the midpoint-heading update.

The state is q = [x, y, θ] and the control u = [v, ω] (linear and angular velocity). One step of
length dt moves along the heading at the middle of the step (the paper's appendix):

    x' = x + dt v cos(θ + dt ω / 2)
    y' = y + dt v sin(θ + dt ω / 2)
    θ' = θ + dt ω

plus an additive process-noise vector w.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["dubins_jacobian", "dubins_step"]


def _check_dt(dt: float) -> None:
    if isinstance(dt, int | float) and not dt > 0:
        raise ValueError(f"dt must be a positive time step in seconds, got {dt!r}")


def dubins_step(
    state: Float[Array, "3"],
    control: Float[Array, "2"],
    dt: float,
    noise: Float[Array, "3"] | None = None,
) -> Float[Array, "3"]:
    """One midpoint-heading step of the unicycle, with optional additive noise.

    Args:
        state: [x, y, θ].
        control: [v, ω], linear (m/s) and angular (rad/s) velocity.
        dt: the step length in seconds (> 0).
        noise: an additive process-noise vector w added to the new state, or None.

    Returns:
        The next state [x, y, θ] (the heading is not wrapped).

    Example:
        >>> import jax.numpy as jnp
        >>> dubins_step(jnp.zeros(3), jnp.array([1.0, 0.0]), 0.5)
        Array([0.5, 0. , 0. ], dtype=float64)
    """
    _check_dt(dt)
    state = jnp.asarray(state)
    control = jnp.asarray(control)
    if state.shape[-1:] != (3,) or control.shape[-1:] != (2,):
        raise ValueError(
            f"dubins_step expects a state of shape (3,) and a control of shape (2,), got "
            f"{state.shape} and {control.shape}"
        )
    v, omega = control[0], control[1]
    heading = state[2] + 0.5 * dt * omega
    delta = jnp.stack([dt * v * jnp.cos(heading), dt * v * jnp.sin(heading), dt * omega])
    new = state + delta
    if noise is not None:
        new = new + noise
    return new


def dubins_jacobian(
    state: Float[Array, "3"], control: Float[Array, "2"], dt: float
) -> Float[Array, "3 3"]:
    """The Jacobian ∂q'/∂q of `dubins_step` with respect to the state (noise-free).

    Example:
        >>> import jax.numpy as jnp
        >>> dubins_jacobian(jnp.zeros(3), jnp.array([1.0, 0.0]), 0.5)[1, 2]
        Array(0.5, dtype=float64)
    """
    _check_dt(dt)
    state = jnp.asarray(state)
    control = jnp.asarray(control)
    v, omega = control[0], control[1]
    heading = state[2] + 0.5 * dt * omega
    zero = jnp.zeros_like(heading)
    one = jnp.ones_like(heading)
    return jnp.stack(
        [
            jnp.stack([one, zero, -dt * v * jnp.sin(heading)]),
            jnp.stack([zero, one, dt * v * jnp.cos(heading)]),
            jnp.stack([zero, zero, one]),
        ]
    )
