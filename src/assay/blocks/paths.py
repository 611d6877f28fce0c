"""Planned paths and tracking them: Bezier curves, a path-tracking controller, force tracking.

A path is a Bezier curve B(s), s in [0, 1], through control points P_0..P_n; its first and last
points are the curve's endpoints. `tracking_command` turns a reference point (and its velocity)
into a desired forward speed and turn rate for a disc robot; `velocity_tracking` turns desired
velocities into the ground force and torque that drive the robot, limited by friction.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from assay.blocks.contact import smoothed_coulomb
from assay.blocks.rigid import RigidBody, cross2
from assay.blocks.trig import sincos

__all__ = [
    "bezier",
    "bezier_velocity",
    "quadratic_path",
    "tracking_command",
    "velocity_tracking",
]


def _check_points(points: Array) -> Array:
    points = jnp.asarray(points)
    if points.ndim != 2 or points.shape[0] < 2:
        raise ValueError(
            f"control points must have shape (n + 1, d) with n >= 1, got {points.shape}"
        )
    return points


def _bernstein(degree: int, s: Array) -> Array:
    """The degree-n Bernstein basis at s, shape (n + 1,)."""
    index = np.arange(degree + 1)
    binomial = np.array([math.comb(degree, int(i)) for i in index], dtype=np.float64)
    s = jnp.asarray(s)
    powers = jnp.stack([s**i * (1.0 - s) ** (degree - i) for i in range(degree + 1)])
    return jnp.asarray(binomial, powers.dtype) * powers


def _curve(points: Array, s: ArrayLike) -> Array:
    """Σ P_i b_{i, n}(s) for the n + 1 points given (unchecked)."""
    return _bernstein(points.shape[0] - 1, jnp.asarray(s)) @ points


def bezier(points: Float[Array, "k d"], s: Float[ArrayLike, ""]) -> Float[Array, " d"]:
    """The Bezier curve through control points `points` at parameter s in [0, 1].

    Example:
        >>> points = jnp.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])
        >>> bezier(points, 0.5)
        Array([1. , 0.5], dtype=float64)
    """
    return _curve(_check_points(points), s)


def bezier_velocity(points: Float[Array, "k d"], s: Float[ArrayLike, ""]) -> Float[Array, " d"]:
    """dB/ds = n Σ (P_{i+1} - P_i) b_{i, n-1}(s): n times the curve of the differences.

    Example:
        >>> bezier_velocity(jnp.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]]), 0.0)  # 2 (P_1 - P_0)
        Array([2., 2.], dtype=float64)
    """
    differences = jnp.diff(_check_points(points), axis=0)
    return differences.shape[0] * _curve(differences, s)


def quadratic_path(
    start: Float[Array, "2"], end: Float[Array, "2"], offset: Float[Array, "2"]
) -> Float[Array, "3 2"]:
    """Control points of a quadratic Bezier from `start` to `end` whose middle control point
    is the midpoint of the two moved by `offset` (a zero offset gives the straight segment).

    Example:
        >>> quadratic_path(jnp.zeros(2), jnp.array([2.0, 0.0]), jnp.array([0.0, 1.0]))
        Array([[0., 0.],
               [1., 1.],
               [2., 0.]], dtype=float64)
    """
    start, end, offset = jnp.asarray(start), jnp.asarray(end), jnp.asarray(offset)
    for label, value in [("start", start), ("end", end), ("offset", offset)]:
        if value.shape != (2,):
            raise ValueError(f"{label} must have shape (2,), got {value.shape}")
    return jnp.stack([start, 0.5 * (start + end) + offset, end])


def tracking_command(
    pose: Float[Array, "3"],
    reference: Float[Array, "2"],
    reference_velocity: Float[Array, "2"],
    k_v: Float[ArrayLike, ""],
    k_w: Float[ArrayLike, ""],
    turn_speed: float = 0.05,
) -> Float[Array, "2"]:
    """Desired [forward speed, turn rate] for a robot following a moving reference point.

    The desired world velocity is u = ṗ_ref + k_v (p_ref - p): the reference's own velocity
    plus a correction proportional to the position error. The robot drives at the component
    v = u·h of u along its heading h and turns toward u at ω = k_w sin∠(h, u), the sine faded out
    linearly when |u| < `turn_speed` so that a robot at rest on its reference does not spin.

    Example:
        >>> tracking_command(jnp.zeros(3), jnp.array([0.1, 0.1]), jnp.zeros(2), 10.0, 10.0)
        Array([1.        , 7.07106781], dtype=float64)
    """
    heading = jnp.stack(sincos(pose[2])[::-1])
    desired = reference_velocity + k_v * (reference - pose[:2])
    scale = jnp.sqrt(jnp.maximum(desired @ desired, turn_speed**2))
    return jnp.stack([desired @ heading, k_w * cross2(heading, desired) / scale])


def velocity_tracking(
    body: RigidBody,
    command: Float[Array, "2"],
    mass: Float[ArrayLike, ""],
    radius: float,
    mu: Float[ArrayLike, ""],
    slip_speed: float,
    gravity: float = 9.81,
) -> Float[Array, "3"]:
    """The ground's force and torque [Fx, Fy, τ] on a wheeled disc robot tracking `command`.

    The wheels move the contact at the commanded velocity (speed `command[0]` along the heading,
    no sideways motion, spin `command[1]`), so the robot slips on the ground at its velocity
    minus that one; the ground's friction on this slip (`smoothed_coulomb`, limit μ m g, slip
    speed ψ_s) drives the robot toward the command and can never exceed the friction limit.
    The turning torque is limited to μ m g r and is linear below the spin ψ_s / r at which the
    rim slips at ψ_s.

    Example:
        >>> robot = RigidBody(jnp.zeros(3), jnp.zeros(3))
        >>> velocity_tracking(robot, jnp.array([3.0, 0.0]), 1.0, 0.1, 0.5, 0.3) + 0.0
        Array([4.905, 0.   , 0.   ], dtype=float64)
    """
    heading = jnp.stack(sincos(body.pose[2])[::-1])
    limit = jnp.asarray(mu) * mass * gravity
    force = smoothed_coulomb(body.velocity[:2] - command[0] * heading, limit, slip_speed)
    torque = smoothed_coulomb(body.velocity[2] - command[1], limit * radius, slip_speed / radius)
    return jnp.concatenate([force, torque[None]])
