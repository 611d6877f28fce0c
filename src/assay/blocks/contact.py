"""Penalty contact between a disc and a box, and smoothed Coulomb friction.

Normal force (paper appendix, after Suh et al.): with φ the signed distance between the bodies
and φ̇ its rate, the normal force pushing them apart has magnitude

    λ = max(-k φ - c φ̇, 0)   when φ < 0,   λ = 0 otherwise,

with stiffness k and damping c (critical damping of a mass m: c = 2 sqrt(m k)). The clip at zero
keeps a separating contact from pulling the bodies together.

Friction is Coulomb friction smoothed below a slip speed ψ_s: the force opposing a slip velocity
ψ is -μ N ψ / max(|ψ|, ψ_s), linear in ψ below ψ_s and of magnitude μ N above it, so it is
continuous everywhere (the paper's μ = (μ_d / ψ_s) ψ below ψ_s).

Points, poses, velocities and slips are arrays or tuples of scalar entries
(`assay.blocks.entries`, bodies as in `assay.blocks.rigid`); each function returns the form it
was given.
"""

from __future__ import annotations

from typing import overload

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from assay.blocks import entries as _entries
from assay.blocks.entries import Vector
from assay.blocks.fusion import compute_once
from assay.blocks.rigid import RigidBody, cross2, point_velocity, rotate

__all__ = [
    "box_signed_distance",
    "critical_damping",
    "disc_box_contact",
    "ground_friction",
    "penalty_normal_force",
    "smoothed_coulomb",
]


def critical_damping(mass: ArrayLike, stiffness: ArrayLike) -> Float[Array, ""]:
    """The damping coefficient 2 sqrt(m k) that critically damps a mass on a spring.

    Example:
        >>> critical_damping(1.0, 300.0)
        Array(34.64101615, dtype=float64, weak_type=True)
    """
    return 2.0 * jnp.sqrt(jnp.asarray(mass) * jnp.asarray(stiffness))


def box_signed_distance(
    point: Vector,
    pose: Vector,
    half_extent: float,
    rounding: float = 0.0,
) -> Float[Array, ""]:
    """Signed distance from `point` to a square box with rounded corners (negative inside).

    The box has centre and heading `pose` and outer half side `half_extent`; its corners are
    rounded with radius `rounding` (0 gives a sharp square).

    Example:
        >>> float(box_signed_distance(jnp.array([2.0, 0.0]), jnp.zeros(3), 0.5))
        1.5
    """
    if not 0.0 <= rounding < half_extent:
        raise ValueError(f"rounding must be in [0, half_extent={half_extent}), got {rounding!r}")
    px, py = _entries.vector(point, 2, "the point")
    x, y, heading = _entries.vector(pose, 3, "the box pose")
    local = rotate(heading, (px - x, py - y), inverse=True)
    qx, qy = (jnp.abs(c) - (half_extent - rounding) for c in local)
    outside_x, outside_y = jnp.maximum(qx, 0.0), jnp.maximum(qy, 0.0)
    squared = outside_x * outside_x + outside_y * outside_y
    # sqrt with a gradient that stays finite where the point is inside (squared == 0).
    safe = jnp.where(squared > 0.0, squared, 1.0)
    outside_distance = jnp.where(squared > 0.0, jnp.sqrt(safe), 0.0)
    inside_distance = jnp.minimum(jnp.maximum(qx, qy), 0.0)
    return outside_distance + inside_distance - rounding


def penalty_normal_force(
    distance: Float[ArrayLike, ""],
    distance_rate: Float[ArrayLike, ""],
    stiffness: Float[ArrayLike, ""],
    damping: Float[ArrayLike, ""],
) -> Float[Array, ""]:
    """The magnitude λ >= 0 of the repulsive penalty force (see the module docstring).

    Example:
        >>> float(penalty_normal_force(-0.01, 0.0, 300.0, 10.0))
        3.0
        >>> float(penalty_normal_force(0.01, -1.0, 300.0, 10.0))
        0.0
    """
    distance = jnp.asarray(distance)
    force = -jnp.asarray(stiffness) * distance - damping * distance_rate
    return jnp.where(distance < 0.0, jnp.maximum(force, 0.0), 0.0)


@overload
def smoothed_coulomb(
    slip: tuple[Array, ...], limit: Float[ArrayLike, ""], slip_speed: float
) -> tuple[Array, ...]: ...


@overload
def smoothed_coulomb(
    slip: Float[ArrayLike, "*d"], limit: Float[ArrayLike, ""], slip_speed: float
) -> Float[Array, "*d"]: ...


def smoothed_coulomb(
    slip: Float[ArrayLike, "*d"] | tuple[Array, ...],
    limit: Float[ArrayLike, ""],
    slip_speed: float,
) -> Float[Array, "*d"] | tuple[Array, ...]:
    """Friction opposing a slip velocity (scalar or vector): -limit · ψ / max(|ψ|, ψ_s).

    Args:
        slip: the slip velocity ψ of the surface the force acts on, a scalar, a vector or a
            tuple of a vector's entries.
        limit: the largest friction force (μ N).
        slip_speed: ψ_s > 0, the speed above which the contact slides at full friction.

    Example:
        >>> smoothed_coulomb(jnp.array([0.15, 0.0]), 2.0, 0.3)
        Array([-1., -0.], dtype=float64)
        >>> float(smoothed_coulomb(3.0, 2.0, 0.3))
        -2.0
    """
    if isinstance(slip_speed, int | float) and not slip_speed > 0:
        raise ValueError(f"slip_speed must be positive, got {slip_speed!r}")
    limit = jnp.asarray(limit)
    if _entries.is_entries(slip):
        components = _entries.vector(slip, len(slip), "the slip")
        squared = _entries.dot(components, components)
    else:
        slip = jnp.asarray(slip)
        components = [slip]
        squared = jnp.sum(slip * slip)
    # max(|ψ|, ψ_s) as sqrt(max(|ψ|², ψ_s²)): differentiable at ψ = 0.
    scale = jnp.sqrt(jnp.maximum(squared, slip_speed**2))
    forces = [-limit * c / scale for c in components]
    return tuple(forces) if _entries.is_entries(slip) else forces[0]


def ground_friction(
    body: RigidBody,
    normal_force: Float[ArrayLike, ""],
    mu: Float[ArrayLike, ""],
    slip_speed: float,
    rotational_arm: float = 0.1,
    rotational_slip: float | None = None,
) -> tuple[Vector, Float[Array, ""]]:
    """Ground friction on a body sliding on the floor: a force and a torque.

    The force is `smoothed_coulomb(v, μ N, ψ_s)`; the torque opposes spinning with limit
    `rotational_arm`·μ·N (0.1·μ·m·g in the paper's box model), linear below `rotational_slip`
    rad/s (default: `slip_speed` read as rad/s).

    Example:
        >>> body = RigidBody(jnp.zeros(3), jnp.array([1.0, 0.0, 1.0]))
        >>> force, torque = ground_friction(body, 9.81, 0.5, 0.3)
        >>> force.round(3), torque.round(3)
        (Array([-4.905, -0.   ], dtype=float64), Array(-0.491, dtype=float64))
    """
    vx, vy, spin = _entries.vector(body.velocity, 3, "the velocity")
    limit = jnp.asarray(mu) * normal_force
    force = smoothed_coulomb((vx, vy), limit, slip_speed)
    spin_slip = slip_speed if rotational_slip is None else rotational_slip
    torque = smoothed_coulomb(spin, rotational_arm * limit, spin_slip)
    return _entries.pack(body.velocity, force), torque


def disc_box_contact(
    disc: RigidBody,
    radius: float,
    box: RigidBody,
    half_extent: float,
    rounding: float,
    stiffness: Float[ArrayLike, ""],
    damping: Float[ArrayLike, ""],
    mu: Float[ArrayLike, ""],
    slip_speed: float,
) -> tuple[Vector, Vector]:
    """Penalty contact with friction between a disc and a box.

    The normal n is the gradient of the box's signed distance at the disc centre c; the contact
    point is p = c - r n on the disc's rim. With v_rel the velocity of the disc's material point
    at p relative to the box's, φ̇ = n·v_rel, the normal force is `penalty_normal_force` and the
    tangential force `smoothed_coulomb` of the tangential slip with limit μ λ.

    Returns:
        ([Fx, Fy, τ] on the disc, [Fx, Fy, τ] on the box), in the world frame and in the form
        of the disc's pose; the forces are equal and opposite, and both are zero when the bodies
        are apart.

    Example:
        >>> disc = RigidBody(jnp.array([0.59, 0.0, 0.0]), jnp.zeros(3))
        >>> box = RigidBody(jnp.zeros(3), jnp.zeros(3))
        >>> on_disc, on_box = disc_box_contact(disc, 0.1, box, 0.5, 0.0, 300.0, 0.0, 0.2, 0.3)
        >>> on_disc.round(6) + 0.0
        Array([3., 0., 0.], dtype=float64)
    """
    cx, cy, _ = _entries.vector(disc.pose, 3, "the disc pose")
    bx, by, _ = _entries.vector(box.pose, 3, "the box pose")
    box_distance, (nx, ny) = jax.value_and_grad(box_signed_distance)(
        (cx, cy), box.pose, half_extent, rounding
    )
    # Computed once: XLA:CPU would otherwise repeat the distance in every kernel that reads it.
    box_distance, nx, ny = compute_once((box_distance, nx, ny))
    distance = box_distance - radius
    point = (cx - radius * nx, cy - radius * ny)
    disc_x, disc_y = point_velocity(disc, point)
    box_x, box_y = point_velocity(box, point)
    relative = (disc_x - box_x, disc_y - box_y)
    normal_force = penalty_normal_force(
        distance, _entries.dot((nx, ny), relative), stiffness, damping
    )
    tangent = (-ny, nx)
    tangential = smoothed_coulomb(_entries.dot(tangent, relative), mu * normal_force, slip_speed)
    fx = normal_force * nx + tangential * tangent[0]
    fy = normal_force * ny + tangential * tangent[1]
    fx, fy = compute_once((fx, fy))
    arm = (point[0] - cx, point[1] - cy)
    box_arm = (point[0] - bx, point[1] - by)
    on_disc = [fx, fy, cross2(arm, (fx, fy))]
    on_box = [-fx, -fy, cross2(box_arm, (-fx, -fy))]
    return _entries.pack(disc.pose, on_disc), _entries.pack(disc.pose, on_box)
