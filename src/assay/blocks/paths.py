"""Planned paths and tracking them: Bezier curves, a path-tracking controller, force tracking.

A path is a Bezier curve B(s), s in [0, 1], through control points P_0..P_n; its first and last
points are the curve's endpoints. `tracking_command` turns a reference point (and its velocity)
into a desired forward speed and turn rate for a disc robot; `velocity_tracking` turns desired
velocities into the ground force and torque that drive the robot, limited by friction.

Points, poses and commands are arrays or tuples of scalar entries (`assay.blocks.entries`, a
curve's control points as a tuple of point tuples); each function returns the form it was given.
"""

from __future__ import annotations

import itertools
import math
from typing import cast

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from assay.blocks import entries as _entries
from assay.blocks.contact import smoothed_coulomb
from assay.blocks.entries import Matrix, Vector
from assay.blocks.fusion import compute_once
from assay.blocks.rigid import RigidBody, cross2
from assay.blocks.trig import sincos

__all__ = [
    "bezier",
    "bezier_velocity",
    "quadratic_path",
    "tracking_command",
    "velocity_tracking",
]


def _check_points(points: Matrix) -> list[list[Array]]:
    """The control points' entries, one list per point."""
    if _entries.is_entries(points):
        first = points[0] if len(points) else ()
        shape: tuple[int, ...] = (len(points), len(first) if _entries.is_entries(first) else 0)
    else:
        shape = tuple(jnp.shape(cast(Array, points)))
    if len(shape) != 2 or shape[0] < 2 or shape[1] < 1:
        raise ValueError(f"control points must have shape (n + 1, d) with n >= 1, got {shape}")
    return _entries.matrix(points, shape[0], shape[1], "the control points")


def _bernstein(degree: int, s: Array) -> list[Array]:
    """The degree-n Bernstein basis at s: n + 1 scalars."""
    s = jnp.asarray(s)
    return [math.comb(degree, i) * (s**i * (1.0 - s) ** (degree - i)) for i in range(degree + 1)]


def _curve(points: list[list[Array]], s: ArrayLike) -> list[Array]:
    """Σ P_i b_{i, n}(s) for the n + 1 points given, one entry per coordinate."""
    basis = _bernstein(len(points) - 1, jnp.asarray(s))
    return [_entries.dot(basis, coordinate) for coordinate in zip(*points, strict=True)]


def bezier(points: Matrix, s: Float[ArrayLike, ""]) -> Vector:
    """The Bezier curve through control points `points` at parameter s in [0, 1].

    Example:
        >>> points = jnp.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])
        >>> bezier(points, 0.5)
        Array([1. , 0.5], dtype=float64)
    """
    return _entries.pack(points, _curve(_check_points(points), s))


def bezier_velocity(points: Matrix, s: Float[ArrayLike, ""]) -> Vector:
    """dB/ds = n Σ (P_{i+1} - P_i) b_{i, n-1}(s): n times the curve of the differences.

    Example:
        >>> bezier_velocity(jnp.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]]), 0.0)  # 2 (P_1 - P_0)
        Array([2., 2.], dtype=float64)
    """
    rows = _check_points(points)
    differences = [
        [b - a for a, b in zip(first, second, strict=True)]
        for first, second in itertools.pairwise(rows)
    ]
    return _entries.pack(points, [len(differences) * c for c in _curve(differences, s)])


def quadratic_path(start: Vector, end: Vector, offset: Vector) -> Matrix:
    """Control points of a quadratic Bezier from `start` to `end` whose middle control point
    is the midpoint of the two moved by `offset` (a zero offset gives the straight segment).

    Example:
        >>> quadratic_path(jnp.zeros(2), jnp.array([2.0, 0.0]), jnp.array([0.0, 1.0]))
        Array([[0., 0.],
               [1., 1.],
               [2., 0.]], dtype=float64)
    """
    first = _entries.vector(start, 2, "start")
    last = _entries.vector(end, 2, "end")
    shift = _entries.vector(offset, 2, "offset")
    middle = [0.5 * (a + b) + c for a, b, c in zip(first, last, shift, strict=True)]
    return _entries.pack_matrix(start, [first, middle, last])


def tracking_command(
    pose: Vector,
    reference: Vector,
    reference_velocity: Vector,
    k_v: Float[ArrayLike, ""],
    k_w: Float[ArrayLike, ""],
    turn_speed: float = 0.05,
) -> Vector:
    """Desired [forward speed, turn rate] for a robot following a moving reference point.

    The desired world velocity is u = ṗ_ref + k_v (p_ref - p): the reference's own velocity
    plus a correction proportional to the position error. The robot drives at the component
    v = u·h of u along its heading h and turns toward u at ω = k_w sin∠(h, u), the sine faded out
    linearly when |u| < `turn_speed` so that a robot at rest on its reference does not spin.

    Example:
        >>> tracking_command(jnp.zeros(3), jnp.array([0.1, 0.1]), jnp.zeros(2), 10.0, 10.0)
        Array([1.        , 7.07106781], dtype=float64)
    """
    x, y, angle = _entries.vector(pose, 3, "the pose")
    reference_x, reference_y = _entries.vector(reference, 2, "the reference")
    velocity_x, velocity_y = _entries.vector(reference_velocity, 2, "the reference velocity")
    sine, cosine = sincos(angle)
    heading = (cosine, sine)
    desired = (velocity_x + k_v * (reference_x - x), velocity_y + k_v * (reference_y - y))
    scale = jnp.sqrt(jnp.maximum(_entries.dot(desired, desired), turn_speed**2))
    speed = _entries.dot(desired, heading)
    # Computed once: XLA:CPU would otherwise repeat the reference and the command in every
    # kernel that reads the command.
    turn = k_w * cross2(heading, desired) / scale
    return _entries.pack(pose, list(compute_once((speed, turn))))


def velocity_tracking(
    body: RigidBody,
    command: Vector,
    mass: Float[ArrayLike, ""],
    radius: float,
    mu: Float[ArrayLike, ""],
    slip_speed: float,
    gravity: float = 9.81,
) -> Vector:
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
    angle = _entries.vector(body.pose, 3, "the pose")[2]
    vx, vy, spin = _entries.vector(body.velocity, 3, "the velocity")
    speed, turn = _entries.vector(command, 2, "the command")
    sine, cosine = sincos(angle)
    limit = jnp.asarray(mu) * mass * gravity
    fx, fy = smoothed_coulomb((vx - speed * cosine, vy - speed * sine), limit, slip_speed)
    torque = smoothed_coulomb(spin - turn, limit * radius, slip_speed / radius)
    return _entries.pack(body.pose, [fx, fy, torque])
