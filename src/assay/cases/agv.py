"""The AGV beacon-placement case (paper Sec. VI-A, appendix Table I).

A unicycle robot drives from near (-2.2, 0.5) to the origin through a doorway in a wall of disc
obstacles. It follows the gradient of a navigation function evaluated at its EKF estimate; the EKF
fuses a compass and squared ranges to two beacons. The design θ is
[k_p, v_scale, b1x, b1y, b2x, b2y]: the controller's turning and speed gains and the beacon
positions. The exogenous parameters are the initial state and the actuation and measurement
noise at each of the 60 steps.

Two variants share one simulator and differ only in three flags (`Variant`):

- ``"paper"`` keeps the three defects of the authors' original code: the squared-range Jacobian
  rows are 2·ẑ_i·(p̂ - b_i), scaled by the predicted squared range ẑ_i = |p̂ - b_i|^2, instead of
  2·(p̂ - b_i); the
  measurement is taken at the state before the step but corrects the prediction after it; the
  heading residual is not wrapped.
- ``"corrected"`` (the default) uses the exact Jacobian, measures the post-step state and wraps
  the heading residual to (-π, π].
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from jaxtyping import Array, Float

from assay._types import Design, Exogenous
from assay.blocks import control, dynamics, ekf, entries, navigation, sensing
from assay.blocks.entries import Matrix, Vector
from assay.cases import Case
from assay.distributions import SinglePrecisionNormal
from assay.problem import DesignProblem
from assay.stl import Requirement

__all__ = [
    "CASE",
    "DESIGN_NAMES",
    "DT",
    "GOAL",
    "INITIAL_COVARIANCE",
    "INITIAL_DESIGN",
    "INITIAL_MEAN",
    "MEASUREMENT_COVARIANCE",
    "OBSTACLES",
    "OBSTACLE_RADIUS",
    "PAPER_OPTIMUM",
    "PROCESS_COVARIANCE",
    "REQUIREMENT",
    "STEPS",
    "VARIANTS",
    "AGVTrace",
    "Variant",
    "cost",
    "figures",
    "initial_carry",
    "max_estimation_error",
    "measurement",
    "measurement_jacobian",
    "plot_trajectories",
    "problem",
    "run_figure",
    "signals",
    "simulate",
    "step",
    "trajectories",
]

DT = 0.5
"""Time step (s)."""
STEPS = 60
"""Number of steps (a 30 s horizon)."""
GOAL = np.zeros(2)
"""The goal position (m)."""
OBSTACLE_RADIUS = 0.2
"""Radius of every obstacle disc (m)."""
OBSTACLES = np.array(
    [(-1.5 - 0.01 * k, sign * (0.4 + 0.1 * k)) for sign in (1.0, -1.0) for k in range(6)]
)
"""Obstacle centres (12, 2): two rows of discs forming a wall with a door around y = 0."""
REQUIREMENT = "G[0,30](clearance > 0) & F[0,30](goal_distance < 0.5)"
"""The AGV's requirement (`assay.stl` text; the metric "requirement" is its violation): never
touch an obstacle, and come within 0.5 m of the goal within the 30 s horizon."""
INITIAL_MEAN = np.array([-2.2, 0.5, 0.0])
"""Mean initial state [x, y, θ]; the EKF starts here."""
INITIAL_COVARIANCE = 0.001 * np.eye(3)
"""Initial-state covariance P0 (also the EKF's initial covariance)."""
PROCESS_COVARIANCE = DT**2 * np.diag([0.001, 0.001, 0.01])
"""Actuation-noise covariance Q = dt^2 diag(0.001, 0.001, 0.01)."""
MEASUREMENT_COVARIANCE = np.diag([0.1, 0.01, 0.01])
"""Measurement-noise covariance R for the measurement ordered [heading, |p-b1|^2, |p-b2|^2].

The paper's table writes diag(0.1, 0.01, 0.01) for [range1, range2, heading]; the authors' code
applied these variances to [heading, range1, range2]. We order the measurement that way, so the
heading has variance 0.1 and each squared range 0.01, as in the code that produced the results.
"""
INITIAL_DESIGN = np.array([0.5, 0.1, -2.0, 0.0, -0.1, 0.0])
"""The paper's initial design [k_p, v_scale, b1x, b1y, b2x, b2y]."""
DESIGN_NAMES = ("k_p", "v_scale", "b1x", "b1y", "b2x", "b2y")
"""The design's entries: the controller's gain and speed scale, then the two beacons' positions."""
PAPER_OPTIMUM = np.array([2.535, 0.0931, -1.695, -1.0, 0.0, -0.828])
"""The optimized design logged by the authors' original run (mean cost 3.145 there)."""
LOWER = np.array([-np.inf, -np.inf, -3.0, -1.0, -3.0, -1.0])
UPPER = np.array([np.inf, np.inf, 0.0, 1.0, 0.0, 1.0])
_ANGLE_MASK = np.array([True, False, False])
_MEASUREMENT_VARIANCES = np.diag(MEASUREMENT_COVARIANCE)


@dataclasses.dataclass(frozen=True)
class Variant:
    """Which of the original code's three defects the simulator reproduces.

    Attributes:
        scaled_range_jacobian: use 2·ẑ_i·(p̂ - b_i) as the squared-range Jacobian rows (ẑ_i the
            predicted squared range at the estimate p̂) instead of the exact 2·(p̂ - b_i).
        measure_before_step: measure the state before the step, but use the measurement to
            correct the prediction for the state after it.
        wrap_angles: wrap the heading residual to (-π, π] in the EKF update.
        navigation_smoothing: τ of the smoothed navigation function (0: the exact one). The
            corrected variant smooths with τ = 0.01, because with the exact V single runs'
            costs jump under tiny design changes and L-BFGS-B stalls (see docs/agv.md).
    """

    scaled_range_jacobian: bool = False
    measure_before_step: bool = False
    wrap_angles: bool = True
    navigation_smoothing: float = 0.01


VARIANTS: dict[str, Variant] = {
    "corrected": Variant(),
    "paper": Variant(
        scaled_range_jacobian=True,
        measure_before_step=True,
        wrap_angles=False,
        navigation_smoothing=0.0,
    ),
}
"""The named variants of the case."""


def _variant(variant: str | Variant) -> Variant:
    if isinstance(variant, Variant):
        return variant
    if variant not in VARIANTS:
        raise ValueError(f"unknown AGV variant {variant!r}; choose one of {sorted(VARIANTS)}")
    return VARIANTS[variant]


class AGVTrace(eqx.Module):
    """What one AGV simulation returns.

    The state-like fields have `STEPS + 1` entries, t = 0 (the initial state and the EKF prior)
    through t = STEPS; `controls` has `STEPS` entries, the control applied in each step.

    Attributes:
        states: true states [x, y, θ].
        estimates: EKF means (the prior at t = 0, posteriors after).
        covariances: EKF covariances, as `estimates`.
        values: the navigation function V at the true position.
        controls: the controls [v, ω].
    """

    states: Float[Array, "T+1 3"]
    estimates: Float[Array, "T+1 3"]
    covariances: Float[Array, "T+1 3 3"]
    values: Float[Array, " T+1"]
    controls: Float[Array, "T 2"]


class _Carry(eqx.Module):
    state: Vector
    belief: ekf.EKFState


def _unpack(theta: Vector) -> tuple[Array, Array, tuple[tuple[Array, Array], ...]]:
    """k_p, v_scale and the beacons ((b1x, b1y), (b2x, b2y)) of a design (array or entries)."""
    if not entries.is_entries(theta):
        theta = jnp.asarray(theta)
        if theta.shape != (6,):
            raise ValueError(
                "an AGV design is [k_p, v_scale, b1x, b1y, b2x, b2y] of shape (6,), got "
                f"{theta.shape}"
            )
    k_p, v_scale, b1x, b1y, b2x, b2y = entries.vector(theta, 6, "an AGV design")
    return k_p, v_scale, ((b1x, b1y), (b2x, b2y))


def _navigation(position: Vector, smoothing: float) -> tuple[Array, Vector]:
    return navigation.navigation_value_and_gradient(
        position,
        OBSTACLES,
        OBSTACLE_RADIUS,
        GOAL,
        attraction=2.0,
        barrier=0.05,
        clearance_min=0.005,
        smoothing=smoothing,
    )


@functools.partial(jax.jit, static_argnums=1)
def _navigation_field(points: Float[Array, "n 2"], smoothing: float) -> Float[Array, " n"]:
    """V at many points, compiled (op by op the figure's field is slow: docs/performance.md)."""
    return jax.vmap(lambda p: _navigation(p, smoothing)[0])(points)


def initial_carry(initial_state: Vector) -> _Carry:
    """The simulation state before the first step: true state and the EKF's prior N(q̄0, P0).

    The carry takes the form of `initial_state`: arrays, or tuples of scalar entries (the form
    `simulate` uses, see `assay.blocks.entries`).

    Example:
        >>> import jax.numpy as jnp
        >>> initial_carry(jnp.array([-2.2, 0.5, 0.0])).belief.cov.shape
        (3, 3)
    """
    state = entries.vector(initial_state, 3, "the initial state")
    dtype = jnp.result_type(state[0])
    mean = entries.pack(initial_state, entries.vector(INITIAL_MEAN, 3, "the mean", dtype))
    covariance = entries.pack_matrix(
        initial_state, entries.matrix(INITIAL_COVARIANCE, 3, 3, "P0", dtype)
    )
    return _Carry(state=entries.pack(initial_state, state), belief=ekf.init(mean, covariance))


def measurement(theta: Vector, state: Vector) -> Vector:
    """The noise-free measurement [heading, |p - b1|^2, |p - b2|^2] of a state.

    Example:
        >>> import jax.numpy as jnp
        >>> measurement(jnp.array(INITIAL_DESIGN), jnp.array([-2.0, 1.0, 0.5])).round(2)
        Array([0.5 , 1.  , 4.61], dtype=float64)
    """
    _, _, beacons = _unpack(theta)
    return entries.concatenate([sensing.compass(state), sensing.squared_ranges(state, beacons)])


def measurement_jacobian(
    theta: Vector, mean: Vector, variant: str | Variant = "corrected"
) -> Matrix:
    """The measurement Jacobian the EKF uses at `mean`: exact, or the paper's scaled rows.

    Example:
        >>> import jax.numpy as jnp
        >>> measurement_jacobian(jnp.array(INITIAL_DESIGN), jnp.array([-2.0, 1.0, 0.5]))[1]
        Array([0., 2., 0.], dtype=float64)
    """
    flags = _variant(variant)
    _, _, beacons = _unpack(theta)
    range_rows = entries.matrix(sensing.squared_range_jacobian(mean, beacons), 2, 3, "rows")
    if flags.scaled_range_jacobian:
        ranges = entries.vector(sensing.squared_ranges(mean, beacons), 2, "ranges")
        range_rows = [[r * e for e in row] for r, row in zip(ranges, range_rows, strict=True)]
    compass_row = entries.matrix(sensing.compass_jacobian(mean), 1, 3, "row")
    return entries.pack_matrix(mean, compass_row + range_rows)


def step(
    theta: Vector,
    carry: _Carry,
    noise: tuple[Vector, Vector],
    variant: str | Variant = "corrected",
) -> tuple[_Carry, tuple[Vector, Vector, Matrix, Array, Vector]]:
    """One simulation step: navigate and control on the estimate, move, predict, measure, update.

    Args:
        theta: the design [k_p, v_scale, b1x, b1y, b2x, b2y].
        carry: the state from `initial_carry` or the previous step.
        noise: (actuation noise w_t, measurement noise v_t) for this step.
        variant: a name in `VARIANTS` or a `Variant`.

    Returns:
        The new carry and (state, estimate, covariance, V(state), control) after the step.

    Example:
        >>> import jax.numpy as jnp
        >>> carry = initial_carry(jnp.array([-2.2, 0.5, 0.0]))
        >>> carry, out = step(jnp.array(INITIAL_DESIGN), carry, (jnp.zeros(3), jnp.zeros(3)))
        >>> out[0].shape
        (3,)
    """
    flags = _variant(variant)
    k_p, v_scale, _ = _unpack(theta)
    actuation_noise, measurement_noise = noise

    belief = carry.belief
    _, gradient = _navigation(belief.mean[:2], flags.navigation_smoothing)
    u = control.gradient_controller(belief.mean[2], gradient, k_p, v_scale)
    new_state = dynamics.dubins_step(carry.state, u, DT, actuation_noise)

    belief = ekf.predict(
        belief,
        lambda q, u: dynamics.dubins_step(q, u, DT),
        u,
        PROCESS_COVARIANCE,
        jacobian=lambda q, u: dynamics.dubins_jacobian(q, u, DT),
    )

    def measure(q: Vector) -> Vector:
        return measurement(theta, q)

    measured = carry.state if flags.measure_before_step else new_state
    clean = entries.vector(measure(measured), 3, "the measurement")
    noisy = [
        a + b for a, b in zip(clean, entries.vector(measurement_noise, 3, "noise"), strict=True)
    ]
    z = entries.pack(measured, noisy)
    H = measurement_jacobian(theta, belief.mean, flags)
    # R is diagonal: fold the three components in one at a time (no 3x3 inverse).
    belief = ekf.update_independent(
        belief,
        measure,
        z,
        _MEASUREMENT_VARIANCES,
        jacobian=H,
        angle_mask=_ANGLE_MASK if flags.wrap_angles else None,
    )
    value, _ = _navigation(new_state[:2], flags.navigation_smoothing)
    out = (new_state, belief.mean, belief.cov, value, u)
    return _Carry(state=new_state, belief=belief), out


def simulate(
    theta: Float[Array, "6"], phi: Exogenous, variant: str | Variant = "corrected"
) -> AGVTrace:
    """Simulate `STEPS` steps of the AGV for design `theta` and one exogenous draw `phi`.

    Args:
        theta: the design [k_p, v_scale, b1x, b1y, b2x, b2y].
        phi: a dict with "initial_state" (3,), "actuation_noise" (STEPS, 3) and
            "measurement_noise" (STEPS, 3), as drawn by `problem().sample_exogenous`.
        variant: a name in `VARIANTS` or a `Variant`.

    Returns:
        The trace after each step.

    Example:
        >>> import jax, jax.numpy as jnp
        >>> p = problem()
        >>> phi = jax.tree.map(lambda x: x[0], p.sample_exogenous(jax.random.key(0), 1))
        >>> simulate(p.design, phi).states.shape
        (61, 3)
    """
    flags = _variant(variant)
    theta = jnp.asarray(theta)
    dtype = theta.dtype
    noise = (
        jnp.asarray(phi["actuation_noise"], dtype),
        jnp.asarray(phi["measurement_noise"], dtype),
    )
    if noise[0].shape != (STEPS, 3) or noise[1].shape != (STEPS, 3):
        raise ValueError(
            f"actuation_noise and measurement_noise must have shape ({STEPS}, 3), got "
            f"{noise[0].shape} and {noise[1].shape}"
        )
    initial_state = jnp.asarray(phi["initial_state"], dtype)
    # The scan carries every scalar of the state as its own array (`assay.blocks.entries`):
    # under vmap each is one contiguous vector over the batch, and XLA:CPU fuses the step into
    # elementwise loops; (batch, 3) arrays (and libm's sine and cosine) ran slower forward and
    # in value and gradient (docs/performance.md).
    carry = initial_carry(tuple(entries.vector(initial_state, 3, "initial_state")))
    columns = tuple(tuple(n[:, i] for i in range(3)) for n in noise)
    # The design's entries are taken out once, before the loop: indexing the (batched) design
    # inside the step made every step's reverse pass pad its gradient contributions back into
    # the design's shape, which XLA fused into copies of the whole reverse step (much slower:
    # docs/performance.md).
    design = tuple(entries.vector(theta, 6, "an AGV design [k_p, v_scale, b1x, b1y, b2x, b2y]"))

    # Rematerialize each step in the backward pass: saving only the carry (and the selected
    # obstacles) per step, rather than every intermediate, halved value-and-gradient time.
    # The loop carries and returns only the covariance's upper triangle (6 of 9 entries).
    def body(packed: Any, step_noise: Any) -> tuple[Any, Any]:
        new_carry, out = step(design, _unpack_carry(packed), step_noise, flags)
        state, mean, cov, value, control = out
        return _pack_carry(new_carry), (state, mean, _upper(cov), value, control)

    _, (states, estimates, upper, values, controls) = jax.lax.scan(
        jax.checkpoint(body, policy=_SAVE_OBSTACLES), _pack_carry(carry), columns
    )
    covariances = _from_upper(upper)
    first_value, _ = _navigation(carry.state[:2], flags.navigation_smoothing)

    def prepend(first: Any, rest: Any) -> Array:
        return jnp.concatenate([jnp.asarray(first)[None], _stacked(rest)])

    return AGVTrace(
        states=prepend(carry.state, states),
        estimates=prepend(carry.belief.mean, estimates),
        covariances=prepend(carry.belief.cov, covariances),
        values=prepend(first_value, values),
        controls=_stacked(controls),
    )


_SAVE_OBSTACLES = jax.checkpoint_policies.save_only_these_names(navigation.SELECTED_OBSTACLES)
_UPPER = [(i, j) for i in range(3) for j in range(i, 3)]


def _upper(matrix: Any) -> tuple[Any, ...]:
    return tuple(matrix[i][j] for i, j in _UPPER)


def _from_upper(upper: tuple[Any, ...]) -> tuple[tuple[Any, ...], ...]:
    lookup = {}
    for entry, (i, j) in zip(upper, _UPPER, strict=True):
        lookup[i, j] = lookup[j, i] = entry
    return tuple(tuple(lookup[i, j] for j in range(3)) for i in range(3))


def _pack_carry(carry: _Carry) -> tuple[Any, Any, Any]:
    return carry.state, carry.belief.mean, _upper(carry.belief.cov)


def _unpack_carry(packed: tuple[Any, Any, Any]) -> _Carry:
    state, mean, upper = packed
    return _Carry(state=state, belief=ekf.EKFState(mean=mean, cov=_from_upper(upper)))


def _stacked(per_step: Any) -> Array:
    """Outputs of the scan in the tuple form (entries of shape (T,)) as one (T, ...) array."""
    if not entries.is_entries(per_step):
        return per_step
    return jnp.stack([_stacked(entry) for entry in per_step], axis=1)


def cost(trace: AGVTrace) -> Float[Array, ""]:
    """The paper's cost: 100·mean(q - q̂)^2 + mean q^2 + 0.1·mean V + 0.1·max V.

    As in the code that produced the paper's numbers, the means of the squared terms run over
    time and over the components of q = [x, y, θ] (so they are the time means of |q - q̂|^2 / 3
    and |q|^2 / 3), and every mean runs over all `STEPS + 1` trace entries, t = 0 included.
    With these choices the "paper" variant reproduces the logged mean costs (3.94 initial,
    3.145 optimized, variance 0.116) within sampling error; the paper's Table I writes the
    squared norms and a sum from t = 1.

    Example:
        >>> import jax, jax.numpy as jnp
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
        >>> import jax, jax.numpy as jnp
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


def _step_noise(covariance: np.ndarray, dtype: Any) -> dist.Distribution:
    """Independent N(0, diag(covariance)) noise at each of the STEPS steps, as one event.

    Drawn in float32 (`SinglePrecisionNormal`): the 360 noise values of a run dominated the
    cost of drawing its exogenous parameters, and float32 draws are faster (docs/performance.md).
    """
    std = jnp.broadcast_to(jnp.asarray(np.sqrt(np.diag(covariance)), dtype), (STEPS, 3))
    # Parameters of the full (STEPS, 3) shape rather than `.expand`: numpyro's expanded sample
    # reshapes the draws, which made them slower to draw (docs/performance.md).
    return SinglePrecisionNormal(jnp.zeros((STEPS, 3), dtype), std).to_event(2)


def problem(variant: str = "corrected") -> DesignProblem:
    """The AGV beacon-placement design problem.

    Args:
        variant: "corrected" (default) or "paper" (the original code's defects; see `Variant`).

    Returns:
        A `DesignProblem` with the paper's initial design, bounds, noise distributions, cost
        and the metric "max_estimation_error".

    Example:
        >>> p = problem("paper")
        >>> p.size, sorted(p.exogenous)
        (6, ['actuation_noise', 'initial_state', 'measurement_noise'])
    """
    flags = _variant(variant)
    float_dtype = jnp.result_type(float)
    exogenous = {
        "initial_state": dist.MultivariateNormal(
            jnp.asarray(INITIAL_MEAN, float_dtype),
            covariance_matrix=jnp.asarray(INITIAL_COVARIANCE, float_dtype),
        ),
        "actuation_noise": _step_noise(PROCESS_COVARIANCE, float_dtype),
        "measurement_noise": _step_noise(MEASUREMENT_COVARIANCE, float_dtype),
    }

    def simulate_variant(theta: Design, phi: Exogenous) -> AGVTrace:
        return simulate(theta, phi, flags)

    return DesignProblem(
        design=jnp.asarray(INITIAL_DESIGN, float_dtype),
        exogenous=exogenous,
        simulate=simulate_variant,
        cost=cost,
        lower=LOWER,
        upper=UPPER,
        metrics={
            "max_estimation_error": max_estimation_error,
            "requirement": Requirement(REQUIREMENT, signals, DT).violation,
        },
        name=f"agv-{variant}",
        design_names=DESIGN_NAMES,
    )


def trajectories(
    design: Float[Array, "6"], phis: Exogenous, variant: str | Variant = "corrected"
) -> tuple[Float[Array, "N T 2"], Float[Array, "N T 2"]]:
    """True and estimated xy paths for a batch of exogenous draws, t = 0 included.

    Returns:
        (true paths, estimated paths), each (N, STEPS + 1, 2).

    Example:
        >>> import jax
        >>> p = problem()
        >>> true, est = trajectories(p.design, p.sample_exogenous(jax.random.key(0), 3))
        >>> true.shape
        (3, 61, 2)
    """
    traces = _batched_simulation(jnp.asarray(design), phis, _variant(variant))
    return traces.states[..., :2], traces.estimates[..., :2]


@functools.partial(jax.jit, static_argnums=2)
def _batched_simulation(design: Array, phis: Exogenous, flags: Variant) -> AGVTrace:
    """`simulate` over a batch of draws, compiled once per variant and batch shape (figures of
    the initial and the optimized design share it; docs/performance.md says what it saves)."""
    return jax.vmap(lambda phi: simulate(design, phi, flags))(phis)


def plot_trajectories(
    ax: Any,
    design: Float[Array, "6"],
    true_paths: Float[Array, "N T 2"],
    estimated_paths: Float[Array, "N T 2"] | None = None,
    resolution: int = 200,
    variant: str | Variant = "corrected",
) -> Any:
    """Draw the navigation function, obstacles, beacons and paths on a matplotlib Axes.

    Args:
        ax: a matplotlib Axes to draw on (nothing is shown or saved).
        design: the design whose beacons are drawn.
        true_paths: (N, T, 2) true xy paths, as from `trajectories`.
        estimated_paths: optional (N, T, 2) estimated paths, drawn dashed.
        resolution: grid points per axis for the navigation-function field.
        variant: whose navigation function to draw (exact or smoothed).

    Returns:
        The Axes.

    Example:
        >>> import jax, matplotlib
        >>> matplotlib.use("Agg")
        >>> import matplotlib.pyplot as plt
        >>> p = problem()
        >>> true, est = trajectories(p.design, p.sample_exogenous(jax.random.key(0), 2))
        >>> ax = plot_trajectories(plt.figure().gca(), p.design, true, est, resolution=20)
    """
    from matplotlib.patches import Circle

    theta = np.asarray(design, dtype=np.float64)
    if theta.shape != (6,):
        raise ValueError(f"design must have shape (6,), got {theta.shape}")
    paths = np.asarray(true_paths)
    if paths.ndim != 3 or paths.shape[-1] != 2:
        raise ValueError(f"true_paths must have shape (N, T, 2), got {paths.shape}")
    xs = np.linspace(-3.0, 0.5, resolution)
    ys = np.linspace(-1.25, 1.25, resolution)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    smoothing = _variant(variant).navigation_smoothing
    values = _navigation_field(jnp.asarray(grid), smoothing)
    field = np.log10(np.asarray(values).reshape(resolution, resolution))
    mesh = ax.contourf(xs, ys, field, levels=30, cmap="magma_r", alpha=0.8)
    ax.figure.colorbar(mesh, ax=ax, label="log10 V")
    for center in OBSTACLES:
        ax.add_patch(Circle(tuple(center), OBSTACLE_RADIUS, color="0.3", zorder=2))
    for path in paths:
        ax.plot(path[:, 0], path[:, 1], color="tab:blue", lw=0.8, alpha=0.7, zorder=3)
    if estimated_paths is not None:
        for path in np.asarray(estimated_paths):
            ax.plot(path[:, 0], path[:, 1], color="tab:cyan", lw=0.8, ls="--", alpha=0.7, zorder=3)
    beacons = theta[2:].reshape(2, 2)
    ax.scatter(
        beacons[:, 0], beacons[:, 1], marker="^", s=80, color="tab:red", zorder=4, label="beacons"
    )
    ax.scatter([GOAL[0]], [GOAL[1]], marker="s", s=60, color="tab:green", zorder=4, label="goal")
    ax.set_xlim(xs[0], xs[-1])
    ax.set_ylim(ys[0], ys[-1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return ax


def figures(
    problem: DesignProblem,
    designs: dict[str, Any],
    key: Any,
    variant: str = "corrected",
    runs: int = 20,
) -> dict[str, Any]:
    """The run's case figure: simulated trajectories of each design (the paper's Figure 5).

    Args:
        problem: the AGV problem the designs belong to.
        designs: label -> design, e.g. {"initial": ..., "optimized": ...}.
        key: the key the shown runs are drawn from (the same runs for every design).
        variant: the problem's variant.
        runs: how many simulated runs to draw per design.

    Returns:
        {"trajectories.png": Figure}, one panel per design.

    Example:
        >>> p = problem()
        >>> figs = figures(p, {"initial": p.design}, jax.random.key(0), runs=2)
        >>> sorted(figs)
        ['trajectories.png']
    """
    from matplotlib.figure import Figure

    phis = problem.sample_exogenous(key, runs)
    figure = Figure(figsize=(6.5, 3.2 * len(designs)), layout="constrained")
    axes = figure.subplots(len(designs), 1, squeeze=False)[:, 0]
    for ax, (label, design) in zip(axes, designs.items(), strict=True):
        true_paths, estimated_paths = trajectories(design, phis, variant)
        plot_trajectories(ax, design, true_paths, estimated_paths, variant=variant)
        ax.set_title(f"{label} design: {runs} runs (solid: true, dashed: estimated)")
    return {"trajectories.png": figure}


def run_figure(
    problem: DesignProblem,
    design: Float[Array, "6"],
    exogenous: Exogenous,
    variant: str = "corrected",
) -> Any:
    """One run's true and estimated path for given draws (the run pipeline draws a certificate's
    worst runs with it).

    Args:
        problem: the AGV problem the design belongs to.
        design: the design simulated.
        exogenous: one run's draws, each name without a batch axis (as `problem.simulate`
            takes them, e.g. `WorstRuns.draws(i)`).
        variant: the problem's variant.

    Returns:
        A matplotlib Figure with one panel.

    Example:
        >>> p = problem()
        >>> phi = {k: v[0] for k, v in p.sample_exogenous(jax.random.key(0), 1).items()}
        >>> len(run_figure(p, p.design, phi).axes)  # the panel and its colour bar
        2
    """
    from matplotlib.figure import Figure

    phis = {name: jnp.asarray(value)[None] for name, value in exogenous.items()}
    true_paths, estimated_paths = trajectories(design, phis, variant)
    figure = Figure(figsize=(6.5, 3.4), layout="constrained")
    ax = plot_trajectories(
        figure.add_subplot(), design, true_paths, estimated_paths, variant=variant
    )
    ax.set_title("one run (solid: true path, dashed: estimated)")
    return figure


CASE = Case(
    problem,
    description="beacon placement and gains for AGV navigation (paper case 1)",
    # the paper certifies the worst estimation error, not the cost
    certify_metric="max_estimation_error",
    figures=figures,
    run_figure=run_figure,
    design_names=DESIGN_NAMES,
    signals=signals,
    dt=DT,
)
"""The AGV case, as `assay run agv` and the other commands find it (`assay.cases.load_case`)."""
