"""The box-pushing case's model: its constants, the `Variant` flags, the state and the simulator.

The simulator is `simulate`: settle, re-reference to the settled box, plan with the network and
push, by explicit Euler steps (`step`) of the box and both robots from `initial_state`. The
scans carry every scalar of the state as its own array (`assay.blocks.entries`), which XLA:CPU
fuses into elementwise loops over the batch (docs/performance.md has the figures). The
design's initial value is `initial_design`. What a push is scored by is in
`assay.cases.manipulation.metrics`; the package `assay.cases.manipulation` makes the problem.

Users import these names from `assay.cases.manipulation`, whose `__all__` lists them (the
physical constants `GRAVITY`, `ROBOT_MASS`, ... stay here); `_variant` serves the package's
other modules.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from assay._types import Design, Exogenous
from assay.blocks import contact, networks, paths, rigid
from assay.blocks import entries as _entries

DT = 0.01
"""Time step (s)."""
SETTLE_STEPS = 50
"""Steps of settling before planning (0.5 s)."""
PUSH_STEPS = 400
"""Steps of pushing (4 s)."""
PLAN_DURATION = 3.5
"""Time (s) over which the reference point runs along the planned path; then it stays at the end."""
GRAVITY = 9.81
"""Gravitational acceleration (m/s^2)."""
BOX_SIDE = 0.61
"""Side of the square box (m); its inertia is m s^2 / 6."""
BOX_ROUNDING = 0.01
"""Corner radius of the box's signed distance (m)."""
ROBOT_MASS = 2.7
"""Mass of each robot (kg)."""
ROBOT_RADIUS = 0.08
"""Radius of each robot's disc (m)."""
STIFFNESS = 300.0
"""Contact stiffness (N/m); the damping is critical for the box mass, 2 sqrt(m_box k)."""
SLIP_SPEED = 0.3
"""Speed (m/s) below which friction is linear in the slip velocity."""
ROTATIONAL_ARM = 0.1
"""Box/ground rotational friction limit is ROTATIONAL_ARM · μ m g."""
ROBOT_OFFSETS = np.array([[-0.385, 0.0, 0.0], [0.0, -0.385, np.pi / 2]])
"""Nominal robot poses in the box frame: beside the box's -x and -y faces, facing it."""
NETWORK_SIZES = (9, 32, 4)
"""Layer sizes of the planner network: 9 inputs, 32 tanh units, 4 outputs."""
NETWORK_KEY = 0
"""Default seed of the planner's initial weights (`problem(network_key=...)` takes another).

The initial mean squared error depends on this draw: over keys 0-19 (N = 2048, sample key 0)
the paper variant's ranged from 0.065 to 0.223 (median 0.106), and key 18 gives 0.162, the
paper's 0.1635 (the paper does not give its seed)."""
GAIN_BOUND = 10.0
"""The tracking gains' initial value and upper bound."""
UNIFORM_RANGES: dict[str, tuple[Any, Any]] = {
    "friction_robot_ground": (0.6, 0.8),
    "friction_box_ground": (0.4, 0.6),
    "friction_box_robot": (0.1, 0.3),
    "box_mass": (0.9, 1.1),
    "desired_pose": ((0.0, 0.0, -np.pi / 4), (0.5, 0.5, np.pi / 4)),
}
"""The uniformly distributed exogenous names and their (low, high) bounds."""
DISPLACEMENT_STD = 0.1
"""Standard deviation of each component of a robot's initial displacement."""

FRICTION_NAMES = ["friction_robot_ground", "friction_box_ground", "friction_box_robot"]
"""The three friction coefficients among the exogenous names (the sensitivity study varies them)."""


@dataclasses.dataclass(frozen=True)
class Variant:
    """Which defects of the original code the simulator reproduces.

    Attributes:
        correlated_uniforms: the problem draws every uniform name at the quantile of its
            "friction_robot_ground" draw (one shared random variate for all seven uniform
            scalars). A property of the sampling (`problem`), not of `simulate`, so that the
            names a study freezes stay frozen and slopes divide by the differences simulated.
        bias_after_activation: the planner adds its hidden bias after the tanh.
        drop_final_step: push for `PUSH_STEPS - 1` steps instead of `PUSH_STEPS`.
    """

    correlated_uniforms: bool = False
    bias_after_activation: bool = False
    drop_final_step: bool = False


VARIANTS: dict[str, Variant] = {
    "corrected": Variant(),
    "paper": Variant(correlated_uniforms=True, bias_after_activation=True, drop_final_step=True),
}
"""The named variants of the case."""


def _variant(variant: str | Variant) -> Variant:
    if isinstance(variant, Variant):
        return variant
    if variant not in VARIANTS:
        raise ValueError(
            f"unknown manipulation variant {variant!r}; choose one of {sorted(VARIANTS)}"
        )
    return VARIANTS[variant]


class PushTrace(eqx.Module):
    """What one simulation returns, in the frame of the settled box.

    Attributes:
        box: box poses [x, y, θ] at the start of pushing and after each push step.
        robots: the two robots' poses, as `box`.
        target: the desired box pose.
        paths: each robot's planned Bezier control points.
        settled: the settled box pose in the original (world) frame.
    """

    box: Float[Array, "T+1 3"]
    robots: Float[Array, "T+1 2 3"]
    target: Float[Array, "3"]
    paths: Float[Array, "2 3 2"]
    settled: Float[Array, "3"]

    @classmethod
    def at_rest(cls, target: Float[ArrayLike, "3"]) -> PushTrace:
        """A trace of one step in which nothing moves: the box, the robots and their paths at
        the origin, the desired box pose `target` (what the metrics' examples measure).

        Example:
            >>> PushTrace.at_rest([0.3, 0.4, 0.1]).box.shape
            (2, 3)
        """
        return cls(
            box=jnp.zeros((2, 3)),
            robots=jnp.zeros((2, 2, 3)),
            target=jnp.asarray(target),
            paths=jnp.zeros((2, 3, 2)),
            settled=jnp.zeros(3),
        )


class State(eqx.Module):
    """The box and the two robots, each a `RigidBody` (as arrays or as tuples of entries)."""

    box: rigid.RigidBody
    robots: tuple[rigid.RigidBody, rigid.RigidBody]

    def as_entries(self) -> State:
        """Every body's pose and velocity as tuples of scalars (what the scans carry)."""
        return State(rigid.as_entries(self.box), _pair(rigid.as_entries, self.robots))


def _pair(function: Any, pair: Any) -> tuple[Any, Any]:
    return function(pair[0]), function(pair[1])


class Physics(eqx.Module):
    """The exogenous physical parameters of one simulation."""

    mu_robot_ground: Array
    mu_box_ground: Array
    mu_box_robot: Array
    box_mass: Array


def initial_design(network_key: int = NETWORK_KEY) -> dict[str, Any]:
    """The paper's initial design: gains [10, 10] and the planner's 0.1·N(0, 1) weights.

    Args:
        network_key: the seed of the planner's weights (a non-negative integer).

    Example:
        >>> networks.count_parameters(initial_design())
        454
    """
    if isinstance(network_key, bool) or not isinstance(network_key, int | np.integer):
        raise ValueError(f"network_key must be an integer seed, got {network_key!r}")
    if network_key < 0:
        raise ValueError(f"network_key must be a non-negative seed, got {network_key}")
    mlp = networks.init_mlp(jax.random.key(int(network_key)), NETWORK_SIZES, scale=0.1)
    dtype = jnp.result_type(float)
    return {
        "gains": jnp.full(2, GAIN_BOUND, dtype),
        "planner": networks.mlp_parameters(mlp),
    }


def step(state: State, commands: Any, physics: Physics) -> State:
    """One explicit Euler step of the box and both robots under the given commands.

    Args:
        state: the box and the two robots.
        commands: each robot's desired [forward speed, turn rate]: an array of shape (2, 2) or
            a pair of commands.
        physics: friction coefficients and box mass.

    Example:
        >>> physics = Physics(*(jnp.asarray(x) for x in (0.7, 0.5, 0.2, 1.0)))
        >>> state = initial_state(jnp.zeros((2, 3)))
        >>> step(state, jnp.zeros((2, 2)), physics).robots[1].pose.shape
        (3,)
    """
    box = state.box
    damping = contact.critical_damping(physics.box_mass, STIFFNESS)
    robot_inertia = rigid.disc_inertia(ROBOT_MASS, ROBOT_RADIUS)
    box_force, box_torque = contact.ground_friction(
        box, physics.box_mass * GRAVITY, physics.mu_box_ground, SLIP_SPEED, ROTATIONAL_ARM
    )
    box_wrench = [*_entries.vector(box_force, 2, "the ground force"), box_torque]
    robots = []
    for robot, command in zip(state.robots, _commands(commands), strict=True):
        drive = paths.velocity_tracking(
            robot, command, ROBOT_MASS, ROBOT_RADIUS, physics.mu_robot_ground, SLIP_SPEED, GRAVITY
        )
        on_robot, on_box = contact.disc_box_contact(
            robot,
            ROBOT_RADIUS,
            box,
            BOX_SIDE / 2,
            BOX_ROUNDING,
            STIFFNESS,
            damping,
            physics.mu_box_robot,
            SLIP_SPEED,
        )
        wrench = _plus(drive, on_robot)
        box_wrench = _plus(box_wrench, on_box)
        force = _entries.pack(robot.pose, wrench[:2])
        robots.append(rigid.euler_step(robot, force, wrench[2], ROBOT_MASS, robot_inertia, DT))
    new_box = rigid.euler_step(
        box,
        _entries.pack(box.pose, box_wrench[:2]),
        box_wrench[2],
        physics.box_mass,
        rigid.box_inertia(physics.box_mass, BOX_SIDE),
        DT,
    )
    return State(new_box, (robots[0], robots[1]))


def _plus(a: Any, b: Any) -> list[Array]:
    """The entrywise sum of two wrenches [Fx, Fy, τ], as entries."""
    return [
        x + y
        for x, y in zip(
            _entries.vector(a, 3, "a wrench"), _entries.vector(b, 3, "a wrench"), strict=True
        )
    ]


def _commands(commands: Any) -> tuple[Any, Any]:
    """The two robots' commands from an array of shape (2, 2) or a pair."""
    if _entries.is_entries(commands):
        if len(commands) != 2:
            raise ValueError(f"commands must be a pair of robot commands, got {len(commands)}")
        return commands[0], commands[1]
    commands = jnp.asarray(commands)
    if commands.shape != (2, 2):
        raise ValueError(f"commands must have shape (2, 2), got {commands.shape}")
    return commands[0], commands[1]


def initial_state(displacements: Float[Array, "2 3"]) -> State:
    """The box at rest at the origin and the robots at rest at `ROBOT_OFFSETS` + displacements.

    Example:
        >>> initial_state(jnp.zeros((2, 3))).robots[1].pose
        Array([ 0.        , -0.385     ,  1.57079633], dtype=float64)
    """
    displacements = jnp.asarray(displacements)
    if displacements.shape != (2, 3):
        raise ValueError(f"displacements must have shape (2, 3), got {displacements.shape}")
    dtype = displacements.dtype
    zeros = jnp.zeros(3, dtype)
    poses = jnp.asarray(ROBOT_OFFSETS, dtype) + displacements
    return State(
        rigid.RigidBody(zeros, zeros),
        (rigid.RigidBody(poses[0], zeros), rigid.RigidBody(poses[1], zeros)),
    )


def _physics(phi: Exogenous, dtype: Any) -> tuple[Physics, Array]:
    """Friction, mass and desired pose from φ."""
    values = {name: jnp.asarray(phi[name], dtype) for name in UNIFORM_RANGES}
    physics = Physics(
        mu_robot_ground=values["friction_robot_ground"],
        mu_box_ground=values["friction_box_ground"],
        mu_box_robot=values["friction_box_robot"],
        box_mass=values["box_mass"],
    )
    return physics, values["desired_pose"]


def _check_design(theta: Design) -> tuple[Array, dict[str, Array]]:
    if not isinstance(theta, dict) or sorted(theta) != ["gains", "planner"]:
        raise ValueError(
            "a manipulation design is a dict with keys ['gains', 'planner'], got "
            f"{sorted(theta) if isinstance(theta, dict) else type(theta).__name__}"
        )
    gains = jnp.asarray(theta["gains"])
    if gains.shape != (2,):
        raise ValueError(f"design['gains'] must be [k_v, k_w] of shape (2,), got {gains.shape}")
    return gains, theta["planner"]


def simulate(theta: Design, phi: Exogenous, variant: str | Variant = "corrected") -> PushTrace:
    """Settle, re-reference, plan with the network and push, for one exogenous draw.

    Args:
        theta: a design shaped like `initial_design()`.
        phi: one draw of every exogenous name (see `problem`).
        variant: a name in `VARIANTS` or a `Variant`.

    Returns:
        The push in the settled box's frame.

    Example:
        >>> from assay.cases.manipulation import problem
        >>> p = problem()
        >>> phi = jax.tree.map(lambda x: x[0], p.sample_exogenous(jax.random.key(0), 1))
        >>> jax.jit(simulate)(p.design, phi).robots.shape
        (401, 2, 3)
    """
    flags = _variant(variant)
    gains, planner = _check_design(theta)
    dtype = gains.dtype
    physics, desired = _physics(phi, dtype)
    offsets = jnp.asarray(ROBOT_OFFSETS, dtype)
    displacements = jnp.stack([jnp.asarray(phi[f"robot{i}_displacement"], dtype) for i in (1, 2)])
    state = initial_state(displacements).as_entries()

    # Settle: the robots command zero velocity while contacts resolve.
    zero = jnp.zeros((), dtype)
    hold = ((zero, zero), (zero, zero))
    settle = jax.checkpoint(lambda s, _: (step(s, hold, physics), None))
    state, _ = jax.lax.scan(settle, state, None, length=SETTLE_STEPS)

    # Re-reference everything to the settled box pose.
    settled = _entries.as_array(state.box.pose)

    def rebase(body: rigid.RigidBody) -> rigid.RigidBody:
        return rigid.RigidBody(
            rigid.to_frame(settled, body.pose), rigid.velocity_to_frame(settled, body.velocity)
        )

    state = State(rebase(state.box), _pair(rebase, state.robots))
    target = _entries.as_array(rigid.to_frame(settled, desired))

    # Plan: one control-point offset per robot, paths to the pushing poses at the target.
    mlp = networks.mlp_from_parameters(planner)
    start = jnp.stack([_entries.as_array(robot.pose) for robot in state.robots])
    features = jnp.concatenate([start.reshape(-1), target])
    control_offsets = networks.mlp_apply(mlp, features, flags.bias_after_activation).reshape(2, 2)
    ends = jax.vmap(lambda offset: rigid.from_frame(target, offset)[:2])(offsets)
    planned = _entries.as_array(jax.vmap(paths.quadratic_path)(start[:, :2], ends, control_offsets))
    # The control points' entries, taken out once before the scan.
    points = [
        tuple(tuple(row) for row in _entries.matrix(planned[i], 3, 2, "the planned path"))
        for i in range(2)
    ]

    k_v, k_w = gains[0], gains[1]

    def push(s: State, t: Array) -> tuple[State, tuple[Array, Array]]:
        progress = jnp.clip(t / PLAN_DURATION, 0.0, 1.0)
        rate = jnp.where(t < PLAN_DURATION, 1.0 / PLAN_DURATION, 0.0)

        def command(robot: rigid.RigidBody, path: tuple[tuple[Array, ...], ...]) -> Any:
            reference = paths.bezier(path, progress)
            velocity = tuple(rate * v for v in paths.bezier_velocity(path, progress))
            return paths.tracking_command(robot.pose, reference, velocity, k_v, k_w)

        new = step(s, tuple(map(command, s.robots, points)), physics)
        poses = jnp.stack([_entries.as_array(robot.pose) for robot in new.robots])
        return new, (_entries.as_array(new.box.pose), poses)

    steps = PUSH_STEPS - 1 if flags.drop_final_step else PUSH_STEPS
    times = DT * jnp.arange(steps, dtype=dtype)
    _, (boxes, robots) = jax.lax.scan(jax.checkpoint(push), state, times)
    return PushTrace(
        box=jnp.concatenate([_entries.as_array(state.box.pose)[None], boxes]),
        robots=jnp.concatenate([start[None], robots]),
        target=target,
        paths=planned,
        settled=settled,
    )
