"""Two-robot collaborative box pushing with a learned planner (paper Sec. VI-B, Table II).

Two disc robots push a square box on the floor toward a desired pose. After 0.5 s of settling
(the robots start next to the box, possibly overlapping it, and hold still), everything is
re-expressed in the frame of the settled box. A planner network maps both robots' poses and the
desired box pose (9 numbers) to one control-point offset (x, y) per robot; each robot then
tracks a quadratic Bezier path from its position to its pushing position beside the box at the
desired pose, for 4 s. The cost is the squared error of the final box pose [x, y, θ].

The design is ``{"gains": [k_v, k_w], "planner": {"layer0_weight", ...}}``: the two tracking
gains (initial 10, bounded above by 10) and the 452 weights and biases of a 9-32-4 tanh MLP
(initial 0.1·N(0, 1) from the seed `network_key`, `NETWORK_KEY` by default), 454 parameters in
all.

Modelling choices the paper leaves open (documented here, constants below): the box's corners
are rounded with radius `BOX_ROUNDING`; each robot is driven by the ground's smoothed Coulomb
friction on the slip between its body and its wheels (`paths.velocity_tracking`), which is the
robot/ground friction and the friction-limited force tracking at once; the planned path is
traversed at constant parameter rate over `PLAN_DURATION` and then held at its end; the robots do
not collide with each other; the box's rotational ground friction is linear below
`SLIP_SPEED` rad/s.

Two variants share one simulator and differ only in three flags (`Variant`):

- ``"paper"`` keeps the defects of the authors' code: all seven uniform draws share one random
  variate (here: the problem's sampler gives every uniform name the quantile of its
  "friction_robot_ground" draw; frozen names stay frozen), the hidden-layer bias is added after
  the tanh, and the final push step is dropped.
- ``"corrected"`` (the default) draws them independently, adds the bias before the tanh and
  simulates every step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from jaxtyping import Array, ArrayLike, Float

from assay._types import Design, Exogenous, Key
from assay.blocks import contact, networks, paths, rigid
from assay.cases import Case, SensitivityStudy
from assay.problem import DesignProblem, independent_draws

__all__ = [
    "BOX_SIDE",
    "CASE",
    "DT",
    "NETWORK_SIZES",
    "PUSH_STEPS",
    "ROBOT_OFFSETS",
    "SETTLE_STEPS",
    "UNIFORM_RANGES",
    "VARIANTS",
    "Physics",
    "PushTrace",
    "State",
    "Variant",
    "cost",
    "figures",
    "heading_error",
    "initial_design",
    "initial_state",
    "plot_push",
    "position_error",
    "problem",
    "simulate",
    "step",
]

DT = 0.01
"""Time step (s)."""
SETTLE_STEPS = 50
"""Steps of settling before planning (0.5 s)."""
PUSH_STEPS = 400
"""Steps of pushing (4 s)."""
PLAN_DURATION = 3.5
"""Time (s) over which the reference point runs along the planned path; then it stays at the end."""
GRAVITY = 9.81
BOX_SIDE = 0.61
"""Side of the square box (m); its inertia is m s^2 / 6."""
BOX_ROUNDING = 0.01
"""Corner radius of the box's signed distance (m)."""
ROBOT_MASS = 2.7
ROBOT_RADIUS = 0.08
STIFFNESS = 300.0
"""Contact stiffness (N/m); the damping is critical for the box mass, 2 sqrt(m_box k)."""
SLIP_SPEED = 0.3
"""Speed (m/s) below which friction is linear in the slip velocity."""
ROTATIONAL_ARM = 0.1
"""Box/ground rotational friction limit is ROTATIONAL_ARM · μ m g."""
ROBOT_OFFSETS = np.array([[-0.385, 0.0, 0.0], [0.0, -0.385, np.pi / 2]])
"""Nominal robot poses in the box frame: beside the box's -x and -y faces, facing it."""
NETWORK_SIZES = (9, 32, 4)
NETWORK_KEY = 0
"""Default seed of the planner's initial weights (`problem(network_key=...)` takes another).

The initial mean squared error depends on this draw: over keys 0-19 (N = 2048, sample key 0)
the paper variant's ranged from 0.065 to 0.223 (median 0.106), and key 18 gives 0.162, the
paper's 0.1635 (the paper does not give its seed)."""
GAIN_BOUND = 10.0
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
    """The box and the two robots (one `RigidBody` with a leading axis of 2)."""

    box: rigid.RigidBody
    robots: rigid.RigidBody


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


def step(state: State, commands: Float[Array, "2 2"], physics: Physics) -> State:
    """One explicit Euler step of the box and both robots under the given commands.

    Args:
        state: the box and the two robots (a batch of two `RigidBody`s).
        commands: each robot's desired [forward speed, turn rate].
        physics: friction coefficients and box mass.

    Example:
        >>> physics = Physics(*(jnp.asarray(x) for x in (0.7, 0.5, 0.2, 1.0)))
        >>> state = initial_state(jnp.zeros((2, 3)))
        >>> step(state, jnp.zeros((2, 2)), physics).robots.pose.shape
        (2, 3)
    """
    box, robots = state.box, state.robots
    damping = contact.critical_damping(physics.box_mass, STIFFNESS)

    def robot_forces(robot: rigid.RigidBody, command: Array) -> tuple[Array, Array]:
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
        return drive + on_robot, on_box

    robot_wrench, box_wrenches = jax.vmap(robot_forces)(robots, commands)
    ground_force, ground_torque = contact.ground_friction(
        box, physics.box_mass * GRAVITY, physics.mu_box_ground, SLIP_SPEED, ROTATIONAL_ARM
    )
    box_wrench = jnp.sum(box_wrenches, axis=0) + jnp.concatenate(
        [ground_force, ground_torque[None]]
    )
    new_box = rigid.euler_step(
        box,
        box_wrench[:2],
        box_wrench[2],
        physics.box_mass,
        rigid.box_inertia(physics.box_mass, BOX_SIDE),
        DT,
    )
    robot_inertia = rigid.disc_inertia(ROBOT_MASS, ROBOT_RADIUS)
    new_robots = jax.vmap(
        lambda r, w: rigid.euler_step(r, w[:2], w[2], ROBOT_MASS, robot_inertia, DT)
    )(robots, robot_wrench)
    return State(new_box, new_robots)


def initial_state(displacements: Float[Array, "2 3"]) -> State:
    """The box at rest at the origin and the robots at rest at `ROBOT_OFFSETS` + displacements.

    Example:
        >>> initial_state(jnp.zeros((2, 3))).robots.pose[1]
        Array([ 0.        , -0.385     ,  1.57079633], dtype=float64)
    """
    displacements = jnp.asarray(displacements)
    if displacements.shape != (2, 3):
        raise ValueError(f"displacements must have shape (2, 3), got {displacements.shape}")
    dtype = displacements.dtype
    zeros = jnp.zeros(3, dtype)
    return State(
        rigid.RigidBody(zeros, zeros),
        rigid.RigidBody(
            jnp.asarray(ROBOT_OFFSETS, dtype) + displacements, jnp.zeros((2, 3), dtype)
        ),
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
    state = initial_state(displacements)

    # Settle: the robots command zero velocity while contacts resolve.
    hold = jnp.zeros((2, 2), dtype)
    settle = jax.checkpoint(lambda s, _: (step(s, hold, physics), None))
    state, _ = jax.lax.scan(settle, state, None, length=SETTLE_STEPS)

    # Re-reference everything to the settled box pose.
    settled = state.box.pose

    def rebase(body: rigid.RigidBody) -> rigid.RigidBody:
        return rigid.RigidBody(
            rigid.to_frame(settled, body.pose), rigid.velocity_to_frame(settled, body.velocity)
        )

    state = State(rebase(state.box), jax.vmap(rebase)(state.robots))
    target = rigid.to_frame(settled, desired)

    # Plan: one control-point offset per robot, paths to the pushing poses at the target.
    mlp = networks.mlp_from_parameters(planner)
    features = jnp.concatenate([state.robots.pose.reshape(-1), target])
    control_offsets = networks.mlp_apply(mlp, features, flags.bias_after_activation).reshape(2, 2)
    ends = jax.vmap(lambda offset: rigid.from_frame(target, offset)[:2])(offsets)
    planned = jax.vmap(paths.quadratic_path)(state.robots.pose[:, :2], ends, control_offsets)

    k_v, k_w = gains[0], gains[1]

    def push(s: State, t: Array) -> tuple[State, tuple[Array, Array]]:
        progress = jnp.clip(t / PLAN_DURATION, 0.0, 1.0)
        rate = jnp.where(t < PLAN_DURATION, 1.0 / PLAN_DURATION, 0.0)

        def command(robot: rigid.RigidBody, points: Array) -> Array:
            reference = paths.bezier(points, progress)
            velocity = rate * paths.bezier_velocity(points, progress)
            return paths.tracking_command(robot.pose, reference, velocity, k_v, k_w)

        new = step(s, jax.vmap(command)(s.robots, planned), physics)
        return new, (new.box.pose, new.robots.pose)

    steps = PUSH_STEPS - 1 if flags.drop_final_step else PUSH_STEPS
    times = DT * jnp.arange(steps, dtype=dtype)
    _, (boxes, robots) = jax.lax.scan(jax.checkpoint(push), state, times)
    return PushTrace(
        box=jnp.concatenate([state.box.pose[None], boxes]),
        robots=jnp.concatenate([state.robots.pose[None], robots]),
        target=target,
        paths=planned,
        settled=settled,
    )


def cost(trace: PushTrace) -> Float[Array, ""]:
    """(x - x_d)^2 + (y - y_d)^2 + (θ - θ_d)^2 at the final box pose.

    Example:
        >>> trace = PushTrace.at_rest([0.3, 0.4, 0.1])
        >>> round(float(cost(trace)), 6)
        0.26
    """
    error = trace.box[-1] - trace.target
    return jnp.sum(error * error)


def position_error(trace: PushTrace) -> Float[Array, ""]:
    """Distance (m) between the final and desired box positions.

    Example:
        >>> trace = PushTrace.at_rest([0.3, 0.4, 0.1])
        >>> round(float(position_error(trace)), 6)
        0.5
    """
    error = trace.box[-1, :2] - trace.target[:2]
    squared = jnp.sum(error * error)
    return jnp.where(squared > 0, jnp.sqrt(jnp.where(squared > 0, squared, 1.0)), 0.0)


def heading_error(trace: PushTrace) -> Float[Array, ""]:
    """|θ - θ_d| (rad) at the final box pose.

    Example:
        >>> trace = PushTrace.at_rest([0.3, 0.4, -0.1])
        >>> round(float(heading_error(trace)), 6)
        0.1
    """
    return jnp.abs(trace.box[-1, 2] - trace.target[2])


def problem(variant: str = "corrected", network_key: int = NETWORK_KEY) -> DesignProblem:
    """The two-robot box-pushing design problem.

    Args:
        variant: "corrected" (default) or "paper" (the original code's defects; see `Variant`).
        network_key: the seed of the initial planner's weights (see `NETWORK_KEY`).

    Returns:
        A `DesignProblem` with the 454-parameter initial design, gains bounded above by 10,
        the exogenous distributions of the paper's Table II and the metrics "position_error"
        and "heading_error".

    Example:
        >>> p = problem("paper")
        >>> p.size, len(p.exogenous)
        (454, 7)
    """
    flags = _variant(variant)
    dtype = jnp.result_type(float)
    exogenous: dict[str, dist.Distribution] = {}
    for name, (low, high) in UNIFORM_RANGES.items():
        low_, high_ = jnp.asarray(low, dtype), jnp.asarray(high, dtype)
        uniform = dist.Uniform(low_, high_)
        exogenous[name] = uniform.to_event(1) if low_.ndim else uniform
    for index in (1, 2):
        exogenous[f"robot{index}_displacement"] = dist.Normal(
            jnp.zeros(3, dtype), jnp.full(3, DISPLACEMENT_STD, dtype)
        ).to_event(1)
    design = initial_design(network_key)
    upper = {
        "gains": np.full(2, GAIN_BOUND),
        "planner": {name: None for name in design["planner"]},
    }

    def simulate_variant(theta: Design, phi: Exogenous) -> PushTrace:
        return simulate(theta, phi, flags)

    return DesignProblem(
        design=design,
        exogenous=exogenous,
        simulate=simulate_variant,
        cost=cost,
        upper=upper,
        metrics={"position_error": position_error, "heading_error": heading_error},
        name=f"manipulation-{variant}"
        + ("" if network_key == NETWORK_KEY else f"-network{network_key}"),
        sampler=_shared_quantile_sampler(exogenous) if flags.correlated_uniforms else None,
    )


def _shared_quantile_sampler(
    exogenous: dict[str, dist.Distribution],
) -> Callable[[Key, int], Exogenous]:
    """The paper variant's draws: independent, then every uniform name moved to the quantile of
    "friction_robot_ground" (the original drew all seven uniform scalars from one key)."""
    low, high = UNIFORM_RANGES["friction_robot_ground"]

    def draw(key: Key, n: int) -> Exogenous:
        phis = independent_draws(exogenous, key, n)
        quantile = (phis["friction_robot_ground"] - low) / (high - low)
        for name, (low_, high_) in UNIFORM_RANGES.items():
            lower, upper = np.asarray(low_), np.asarray(high_)
            shared = quantile.reshape((n,) + (1,) * lower.ndim)
            phis[name] = jnp.asarray(lower, shared.dtype) + (upper - lower) * shared
        return phis

    return draw


# --- figures ------------------------------------------------------------------------------------


def _box_corners(pose: np.ndarray) -> np.ndarray:
    half = BOX_SIDE / 2
    local = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return local @ np.array([[c, s], [-s, c]]) + pose[:2]


def plot_push(ax: Any, trace: PushTrace, title: str | None = None) -> Any:
    """Draw one push on a matplotlib Axes: box start (light), end (dark), striped target, paths.

    Example:
        >>> import matplotlib.figure
        >>> trace = PushTrace.at_rest([0.3, 0.4, 0.1])
        >>> ax = plot_push(matplotlib.figure.Figure().gca(), trace, "a push")
    """
    from matplotlib.patches import Circle, Polygon

    box = np.asarray(trace.box)
    robots = np.asarray(trace.robots)
    target = np.asarray(trace.target)
    ax.add_patch(Polygon(_box_corners(target), fill=False, hatch="//", ec="tab:green", lw=1.0))
    ax.add_patch(Polygon(_box_corners(box[0]), color="tab:orange", alpha=0.3))
    ax.add_patch(Polygon(_box_corners(box[-1]), color="tab:orange", alpha=0.8))
    colours = ["tab:blue", "tab:purple"]
    for i, colour in enumerate(colours):
        ax.plot(robots[:, i, 0], robots[:, i, 1], color=colour, lw=1.0)
        points = np.asarray(trace.paths[i])
        ax.plot(points[:, 0], points[:, 1], color=colour, lw=0.5, ls=":", marker=".")
        for pose, alpha in [(robots[0, i], 0.3), (robots[-1, i], 0.9)]:
            ax.add_patch(Circle(tuple(pose[:2]), ROBOT_RADIUS, color=colour, alpha=alpha))
    ax.set_xlim(-0.8, 1.2)
    ax.set_ylim(-0.8, 1.2)
    ax.set_aspect("equal")
    if title is not None:
        ax.set_title(title)
    return ax


def figures(problem: DesignProblem, designs: dict[str, Design], key: Key) -> dict[str, Any]:
    """The case's figures: "pushes.png" (one push per design, side by side, paper Fig. 10) and
    "pushes-grid.png" (a 3x3 grid of random pushes of the optimized design, Fig. 13).

    Args:
        problem: the problem (its simulator and exogenous distributions are used).
        designs: designs by label, e.g. {"initial": ..., "optimized": ...}.
        key: the key the pushes' exogenous draws come from.

    Returns:
        Figures by file name (`matplotlib.figure.Figure`s; nothing is shown).

    Example:
        >>> p = problem()
        >>> sorted(figures(p, {"initial": p.design}, jax.random.key(0)))
        ['pushes-grid.png', 'pushes.png']
    """
    from matplotlib.figure import Figure

    if not designs:
        raise ValueError("designs must name at least one design, got an empty dict")
    with jax.numpy_rank_promotion("allow"):
        phis = problem.sample_exogenous(key, 9)
    batch = jax.jit(jax.vmap(problem.simulate, in_axes=(None, 0)))

    side = Figure(figsize=(4.5 * len(designs), 4.5))
    axes = side.subplots(1, len(designs), squeeze=False)[0]
    first = jax.tree.map(lambda x: x[:1], phis)
    for ax, (label, design) in zip(axes, designs.items(), strict=True):
        trace = jax.tree.map(lambda x: x[0], batch(design, first))
        plot_push(ax, trace, f"{label}: cost {float(cost(trace)):.3g}")
    side.tight_layout()

    label = "optimized" if "optimized" in designs else list(designs)[-1]
    traces = batch(designs[label], phis)
    grid = Figure(figsize=(10, 10))
    for i, ax in enumerate(grid.subplots(3, 3).ravel()):
        trace = jax.tree.map(lambda x, i=i: x[i], traces)
        plot_push(ax, trace, f"cost {float(cost(trace)):.3g}")
    grid.suptitle(f"{label} design, random pushes")
    grid.tight_layout()
    return {"pushes.png": side, "pushes-grid.png": grid}


CASE = Case(
    problem,
    description="two-robot box pushing with a learned planner (paper case 2)",
    certify_metric="cost",
    # the paper's study: vary the three friction coefficients, hold the rest
    sensitivity=SensitivityStudy(
        vary=FRICTION_NAMES,
        nominal={
            "box_mass": 1.0,
            "desired_pose": [0.3, 0.3, 0.3],
            "robot1_displacement": [0.0, 0.0, 0.0],
            "robot2_displacement": [0.0, 0.0, 0.0],
        },
    ),
    figures=figures,
)
"""The box-pushing case, as `assay run manipulation` and the other commands find it
(`assay.cases.load_case`)."""
