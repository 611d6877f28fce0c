"""Planar rigid bodies: pose [x, y, θ], velocity [vx, vy, ω], explicit Euler integration.

A body's state is a `RigidBody` value (a pytree). Forces are given in the world frame; the
body's mass properties are passed alongside rather than stored, so that a batch of bodies with
random masses is one array operation. Helper functions re-express poses and velocities in the
frame of another pose (the box-pushing case re-references everything to the settled box).

Poses, velocities, points and forces are arrays or tuples of scalar entries
(`assay.blocks.entries`); each function returns the form it was given, and `as_entries` and
`as_arrays` convert a body.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from assay.blocks import entries as _entries
from assay.blocks.entries import Vector
from assay.blocks.trig import sincos

__all__ = [
    "RigidBody",
    "as_arrays",
    "as_entries",
    "box_inertia",
    "cross2",
    "disc_inertia",
    "euler_step",
    "from_frame",
    "perp",
    "point_velocity",
    "rotate",
    "to_frame",
    "velocity_to_frame",
]


class RigidBody(eqx.Module):
    """The state of a planar rigid body (or a batch of them, with leading axes).

    Attributes:
        pose: [x, y, θ] (m, m, rad), an array or a tuple of three scalars.
        velocity: [vx, vy, ω] (m/s, m/s, rad/s), in the world frame, in the form of `pose`.
    """

    pose: Vector
    velocity: Vector


def as_entries(body: RigidBody) -> RigidBody:
    """`body` with its pose and velocity as tuples of scalars (the form fast scans carry).

    Example:
        >>> as_entries(RigidBody(jnp.zeros(3), jnp.ones(3))).velocity[2]
        Array(1., dtype=float64)
    """
    return RigidBody(
        tuple(_entries.vector(body.pose, 3, "the pose")),
        tuple(_entries.vector(body.velocity, 3, "the velocity")),
    )


def as_arrays(body: RigidBody) -> RigidBody:
    """`body` with its pose and velocity as arrays of shape (3,).

    Example:
        >>> as_arrays(as_entries(RigidBody(jnp.zeros(3), jnp.ones(3)))).velocity
        Array([1., 1., 1.], dtype=float64)
    """
    return RigidBody(_entries.as_array(body.pose), _entries.as_array(body.velocity))


def disc_inertia(mass: ArrayLike, radius: ArrayLike) -> Float[Array, ""]:
    """Moment of inertia m r^2 / 2 of a uniform disc about its centre.

    Example:
        >>> disc_inertia(2.0, 0.5)
        Array(0.25, dtype=float64, weak_type=True)
    """
    return 0.5 * jnp.asarray(mass) * jnp.asarray(radius) ** 2


def box_inertia(mass: ArrayLike, side: ArrayLike) -> Float[Array, ""]:
    """Moment of inertia m s^2 / 6 of a uniform square of side s about its centre.

    Example:
        >>> box_inertia(6.0, 1.0)
        Array(1., dtype=float64, weak_type=True)
    """
    return jnp.asarray(mass) * jnp.asarray(side) ** 2 / 6.0


def perp(vector: Vector) -> Vector:
    """The vector rotated by +90°: (x, y) -> (-y, x).

    Example:
        >>> perp(jnp.array([1.0, 0.0]))
        Array([-0.,  1.], dtype=float64)
    """
    x, y = _entries.vector(vector, 2, "the vector")
    return _entries.pack(vector, [-y, x])


def cross2(a: Vector, b: Vector) -> Float[Array, ""]:
    """The planar cross product a_x b_y - a_y b_x.

    Example:
        >>> cross2(jnp.array([1.0, 0.0]), jnp.array([0.0, 2.0]))
        Array(2., dtype=float64)
    """
    ax, ay = _entries.vector(a, 2, "a")
    bx, by = _entries.vector(b, 2, "b")
    return ax * by - ay * bx


def rotate(angle: Float[ArrayLike, ""], vector: Vector, inverse: bool = False) -> Vector:
    """`vector` rotated by `angle` (by -`angle` where `inverse`, which expresses a world vector
    in the axes of a frame with heading `angle`).

    Example:
        >>> rotate(jnp.pi / 2, jnp.array([1.0, 0.0])).round(12) + 0.0
        Array([0., 1.], dtype=float64)
    """
    x, y = _entries.vector(vector, 2, "the vector")
    sine, cosine = sincos(angle)
    if inverse:
        sine = -sine
    return _entries.pack(vector, [cosine * x - sine * y, sine * x + cosine * y])


def point_velocity(body: RigidBody, point: Vector) -> Vector:
    """World velocity of the material point of `body` at world position `point`.

    Example:
        >>> body = RigidBody(jnp.zeros(3), jnp.array([0.0, 0.0, 1.0]))
        >>> point_velocity(body, jnp.array([1.0, 0.0])) + 0.0
        Array([0., 1.], dtype=float64)
    """
    x, y, _ = _entries.vector(body.pose, 3, "the pose")
    vx, vy, spin = _entries.vector(body.velocity, 3, "the velocity")
    px, py = _entries.vector(point, 2, "the point")
    return _entries.pack(point, [vx + spin * -(py - y), vy + spin * (px - x)])


def euler_step(
    body: RigidBody,
    force: Vector,
    torque: Float[ArrayLike, ""],
    mass: Float[ArrayLike, ""],
    inertia: Float[ArrayLike, ""],
    dt: float,
) -> RigidBody:
    """One explicit Euler step: pose += dt·velocity, velocity += dt·[F/m, τ/I].

    Example:
        >>> body = RigidBody(jnp.zeros(3), jnp.array([1.0, 0.0, 0.0]))
        >>> new = euler_step(body, jnp.array([0.0, 2.0]), 0.0, 1.0, 1.0, 0.5)
        >>> new.pose, new.velocity
        (Array([0.5, 0. , 0. ], dtype=float64), Array([1., 1., 0.], dtype=float64))
    """
    if isinstance(dt, int | float) and not dt > 0:
        raise ValueError(f"dt must be a positive time step in seconds, got {dt!r}")
    fx, fy = _entries.vector(force, 2, "force")
    pose = _entries.vector(body.pose, 3, "the pose")
    velocity = _entries.vector(body.velocity, 3, "the velocity")
    acceleration = [fx / mass, fy / mass, jnp.asarray(torque) / inertia]
    return RigidBody(
        _entries.pack(body.pose, [p + dt * v for p, v in zip(pose, velocity, strict=True)]),
        _entries.pack(
            body.velocity, [v + dt * a for v, a in zip(velocity, acceleration, strict=True)]
        ),
    )


def to_frame(reference: Vector, pose: Vector) -> Vector:
    """`pose` expressed in the frame of the pose `reference` (angles are not wrapped).

    Example:
        >>> to_frame(jnp.array([1.0, 0.0, jnp.pi / 2]), jnp.array([1.0, 1.0, jnp.pi / 2])).round(9)
        Array([1., 0., 0.], dtype=float64)
    """
    rx, ry, heading = _entries.vector(reference, 3, "the reference pose")
    x, y, angle = _entries.vector(pose, 3, "the pose")
    dx, dy = rotate(heading, (x - rx, y - ry), inverse=True)
    return _entries.pack(pose, [dx, dy, angle - heading])


def from_frame(reference: Vector, pose: Vector) -> Vector:
    """The world pose of `pose` given in the frame of `reference` (inverse of `to_frame`).

    Example:
        >>> from_frame(jnp.array([1.0, 0.0, jnp.pi / 2]), jnp.array([1.0, 0.0, 0.0])).round(3)
        Array([1.   , 1.   , 1.571], dtype=float64)
    """
    rx, ry, heading = _entries.vector(reference, 3, "the reference pose")
    x, y, angle = _entries.vector(pose, 3, "the pose")
    dx, dy = rotate(heading, (x, y))
    return _entries.pack(pose, [rx + dx, ry + dy, angle + heading])


def velocity_to_frame(reference: Vector, velocity: Vector) -> Vector:
    """A world velocity [vx, vy, ω] with its linear part rotated into `reference`'s axes.

    Example:
        >>> reference = jnp.array([0.0, 0.0, jnp.pi / 2])
        >>> velocity_to_frame(reference, jnp.array([0.0, 1.0, 0.5])).round(9)
        Array([1. , 0. , 0.5], dtype=float64)
    """
    heading = _entries.vector(reference, 3, "the reference pose")[2]
    vx, vy, spin = _entries.vector(velocity, 3, "the velocity")
    local_x, local_y = rotate(heading, (vx, vy), inverse=True)
    return _entries.pack(velocity, [local_x, local_y, spin])
