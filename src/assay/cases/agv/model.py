"""The AGV case's model: its constants, the `Variant` flags and the simulator.

The simulator is `simulate`: `STEPS` steps (`step`) of a unicycle that follows the gradient of
the navigation function at its EKF estimate, with the EKF's measurement model (`measurement`,
`measurement_jacobian`) and its state before the first step (`initial_carry`). What a run is
scored by is in `assay.cases.agv.metrics`; the package `assay.cases.agv` makes the problem.

Users import these names from `assay.cases.agv`, whose `__all__` lists them; the private helpers
here (`_variant`, `_navigation`) serve the package's other modules.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from assay._types import Exogenous
from assay.blocks import control, dynamics, ekf, entries, navigation, sensing
from assay.blocks.entries import Matrix, Vector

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
"""The design's lower bounds: the gains are free, the beacons lie in [-3, 0] x [-1, 1]."""
UPPER = np.array([np.inf, np.inf, 0.0, 1.0, 0.0, 1.0])
"""The design's upper bounds (see `LOWER`)."""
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
        >>> import jax
        >>> from assay.cases.agv import problem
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
