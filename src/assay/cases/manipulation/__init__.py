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

Modelling choices the paper leaves open (documented here, constants in
`assay.cases.manipulation.model`): the box's corners are rounded with radius `BOX_ROUNDING`; each
robot is driven by the ground's smoothed Coulomb friction on the slip between its body and its
wheels (`paths.velocity_tracking`), which is the robot/ground friction and the friction-limited
force tracking at once; the planned path is traversed at constant parameter rate over
`PLAN_DURATION` and then held at its end; the robots do not collide with each other; the box's
rotational ground friction is linear below `SLIP_SPEED` rad/s.

Two variants share one simulator and differ only in three flags (`Variant`):

- ``"paper"`` keeps the defects of the authors' code: all seven uniform draws share one random
  variate (here: the problem's sampler gives every uniform name the quantile of its
  "friction_robot_ground" draw; frozen names stay frozen), the hidden-layer bias is added after
  the tanh, and the final push step is dropped.
- ``"corrected"`` (the default) draws them independently, adds the bias before the tanh and
  simulates every step.

The case is split by concern: `assay.cases.manipulation.model` holds the constants, the variants,
the state and the simulator, `assay.cases.manipulation.metrics` the cost and the metrics of a
push, and `assay.cases.manipulation.figures` the figures. This package makes the problem
(`problem`), defines the case (`CASE`) and re-exports the public names of all three.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist

from assay._types import Design, Exogenous, Key
from assay.cases import Case, SensitivityStudy
from assay.cases.manipulation.figures import figures, plot_push, run_figure
from assay.cases.manipulation.metrics import cost, heading_error, position_error
from assay.cases.manipulation.model import (
    BOX_SIDE,
    DISPLACEMENT_STD,
    DT,
    FRICTION_NAMES,
    GAIN_BOUND,
    NETWORK_KEY,
    NETWORK_SIZES,
    PUSH_STEPS,
    ROBOT_OFFSETS,
    SETTLE_STEPS,
    UNIFORM_RANGES,
    VARIANTS,
    Physics,
    PushTrace,
    State,
    Variant,
    _variant,
    initial_design,
    initial_state,
    simulate,
    step,
)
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
    "run_figure",
    "simulate",
    "step",
]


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

    # `simulate` is captured (a closure cell), not read as a global: the problem's fingerprint
    # hashes the files of the functions a simulator captures, and so counts model.py's code.
    simulator = simulate

    def simulate_variant(theta: Design, phi: Exogenous) -> PushTrace:
        return simulator(theta, phi, flags)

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
    run_figure=run_figure,
)
"""The box-pushing case, as `assay run manipulation` and the other commands find it
(`assay.cases.load_case`)."""
