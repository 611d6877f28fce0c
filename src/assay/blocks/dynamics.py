"""Discrete-time Dubins (unicycle) dynamics with the midpoint-heading update.

The state is q = [x, y, θ] and the control u = [v, ω] (linear and angular velocity). One step of
length dt moves along the heading at the middle of the step (the paper's appendix):

    x' = x + dt v cos(θ + dt ω / 2)
    y' = y + dt v sin(θ + dt ω / 2)
    θ' = θ + dt ω

plus an additive process-noise vector w. States, controls and noise are arrays or tuples of
scalar entries (`assay.blocks.entries`); each function returns the form it was given.
"""

from __future__ import annotations

import jax.numpy as jnp

from assay.blocks import entries as _entries
from assay.blocks.entries import Matrix, Vector
from assay.blocks.trig import sincos

__all__ = ["dubins_jacobian", "dubins_step"]


def _check_dt(dt: float) -> None:
    if isinstance(dt, int | float) and not dt > 0:
        raise ValueError(f"dt must be a positive time step in seconds, got {dt!r}")


def dubins_step(state: Vector, control: Vector, dt: float, noise: Vector | None = None) -> Vector:
    """One midpoint-heading step of the unicycle, with optional additive noise.

    Args:
        state: [x, y, θ], an array of shape (3,) or a tuple of 3 scalars.
        control: [v, ω], linear (m/s) and angular (rad/s) velocity.
        dt: the step length in seconds (> 0).
        noise: an additive process-noise vector w added to the new state, or None.

    Returns:
        The next state [x, y, θ] in the form of `state` (the heading is not wrapped).

    Example:
        >>> import jax.numpy as jnp
        >>> dubins_step(jnp.zeros(3), jnp.array([1.0, 0.0]), 0.5)
        Array([0.5, 0. , 0. ], dtype=float64)
    """
    _check_dt(dt)
    x, y, theta = _entries.vector(state, 3, "the dubins_step state")
    v, omega = _entries.vector(control, 2, "the dubins_step control")
    sine, cosine = sincos(theta + 0.5 * dt * omega)
    new = [x + dt * v * cosine, y + dt * v * sine, theta + dt * omega]
    if noise is not None:
        new = [a + b for a, b in zip(new, _entries.vector(noise, 3, "the noise"), strict=True)]
    return _entries.pack(state, new)


def dubins_jacobian(state: Vector, control: Vector, dt: float) -> Matrix:
    """The Jacobian ∂q'/∂q of `dubins_step` with respect to the state (noise-free).

    Example:
        >>> import jax.numpy as jnp
        >>> dubins_jacobian(jnp.zeros(3), jnp.array([1.0, 0.0]), 0.5)[1, 2]
        Array(0.5, dtype=float64)
    """
    _check_dt(dt)
    _, _, theta = _entries.vector(state, 3, "the dubins_jacobian state")
    v, omega = _entries.vector(control, 2, "the dubins_jacobian control")
    sine, cosine = sincos(theta + 0.5 * dt * omega)
    zero, one = jnp.zeros_like(sine), jnp.ones_like(sine)
    rows = [[one, zero, -dt * v * sine], [zero, one, dt * v * cosine], [zero, zero, one]]
    return _entries.pack_matrix(state, rows)
