"""Planar rigid bodies: pose [x, y, θ], velocity [vx, vy, ω], explicit Euler integration.

A body's state is a `RigidBody` value (a pytree). Forces are given in the world frame; the
body's mass properties are passed alongside rather than stored, so that a batch of bodies with
random masses is one array operation. Helper functions re-express poses and velocities in the
frame of another pose (the box-pushing case re-references everything to the settled box).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from assay.blocks.trig import sincos

__all__ = [
    "RigidBody",
    "box_inertia",
    "cross2",
    "disc_inertia",
    "euler_step",
    "from_frame",
    "perp",
    "point_velocity",
    "rotation",
    "to_frame",
    "velocity_to_frame",
]


class RigidBody(eqx.Module):
    """The state of a planar rigid body (or a batch of them, with leading axes).

    Attributes:
        pose: [x, y, θ] (m, m, rad).
        velocity: [vx, vy, ω] (m/s, m/s, rad/s), in the world frame.
    """

    pose: Float[Array, "... 3"]
    velocity: Float[Array, "... 3"]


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


def perp(vector: Float[Array, "2"]) -> Float[Array, "2"]:
    """The vector rotated by +90°: (x, y) -> (-y, x).

    Example:
        >>> perp(jnp.array([1.0, 0.0]))
        Array([-0.,  1.], dtype=float64)
    """
    return jnp.stack([-vector[1], vector[0]])


def cross2(a: Float[Array, "2"], b: Float[Array, "2"]) -> Float[Array, ""]:
    """The planar cross product a_x b_y - a_y b_x.

    Example:
        >>> cross2(jnp.array([1.0, 0.0]), jnp.array([0.0, 2.0]))
        Array(2., dtype=float64)
    """
    return a[0] * b[1] - a[1] * b[0]


def rotation(angle: Float[ArrayLike, ""]) -> Float[Array, "2 2"]:
    """The 2x2 rotation matrix of `angle`.

    Example:
        >>> rotation(0.0)
        Array([[ 1., -0.],
               [ 0.,  1.]], dtype=float64)
    """
    angle = jnp.asarray(angle, dtype=jnp.result_type(float))
    s, c = sincos(angle)
    return jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])


def point_velocity(body: RigidBody, point: Float[Array, "2"]) -> Float[Array, "2"]:
    """World velocity of the material point of `body` at world position `point`.

    Example:
        >>> body = RigidBody(jnp.zeros(3), jnp.array([0.0, 0.0, 1.0]))
        >>> point_velocity(body, jnp.array([1.0, 0.0])) + 0.0
        Array([0., 1.], dtype=float64)
    """
    return body.velocity[:2] + body.velocity[2] * perp(point - body.pose[:2])


def euler_step(
    body: RigidBody,
    force: Float[Array, "2"],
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
    force = jnp.asarray(force)
    if force.shape != (2,):
        raise ValueError(f"force must have shape (2,), got {force.shape}")
    acceleration = jnp.concatenate([force / mass, jnp.reshape(jnp.asarray(torque) / inertia, (1,))])
    return RigidBody(body.pose + dt * body.velocity, body.velocity + dt * acceleration)


def to_frame(reference: Float[Array, "3"], pose: Float[Array, "3"]) -> Float[Array, "3"]:
    """`pose` expressed in the frame of the pose `reference` (angles are not wrapped).

    Example:
        >>> to_frame(jnp.array([1.0, 0.0, jnp.pi / 2]), jnp.array([1.0, 1.0, jnp.pi / 2])).round(9)
        Array([1., 0., 0.], dtype=float64)
    """
    offset = rotation(reference[2]).T @ (pose[:2] - reference[:2])
    return jnp.concatenate([offset, pose[2:] - reference[2:]])


def from_frame(reference: Float[Array, "3"], pose: Float[Array, "3"]) -> Float[Array, "3"]:
    """The world pose of `pose` given in the frame of `reference` (inverse of `to_frame`).

    Example:
        >>> from_frame(jnp.array([1.0, 0.0, jnp.pi / 2]), jnp.array([1.0, 0.0, 0.0])).round(3)
        Array([1.   , 1.   , 1.571], dtype=float64)
    """
    position = reference[:2] + rotation(reference[2]) @ pose[:2]
    return jnp.concatenate([position, pose[2:] + reference[2:]])


def velocity_to_frame(
    reference: Float[Array, "3"], velocity: Float[Array, "3"]
) -> Float[Array, "3"]:
    """A world velocity [vx, vy, ω] with its linear part rotated into `reference`'s axes.

    Example:
        >>> reference = jnp.array([0.0, 0.0, jnp.pi / 2])
        >>> velocity_to_frame(reference, jnp.array([0.0, 1.0, 0.5])).round(9)
        Array([1. , 0. , 0.5], dtype=float64)
    """
    return jnp.concatenate([rotation(reference[2]).T @ velocity[:2], velocity[2:]])
