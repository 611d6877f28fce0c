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
  2·(p̂ - b_i); the measurement is taken at the state before the step but corrects the
  prediction after it; the heading residual is not wrapped.
- ``"corrected"`` (the default) uses the exact Jacobian, measures the post-step state and wraps
  the heading residual to (-π, π].

The case is split by concern: `assay.cases.agv.model` holds the constants, the variants and the
simulator, `assay.cases.agv.metrics` the cost and the metrics of a run, and
`assay.cases.agv.figures` the figures. This package makes the problem (`problem`), defines the
case (`CASE`) and re-exports the public names of all three.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist

from assay._types import Design, Exogenous
from assay.cases import Case
from assay.cases.agv.figures import figures, plot_trajectories, run_figure, trajectories
from assay.cases.agv.metrics import cost, max_estimation_error, signals
from assay.cases.agv.model import (
    DESIGN_NAMES,
    DT,
    GOAL,
    INITIAL_COVARIANCE,
    INITIAL_DESIGN,
    INITIAL_MEAN,
    LOWER,
    MEASUREMENT_COVARIANCE,
    OBSTACLE_RADIUS,
    OBSTACLES,
    PAPER_OPTIMUM,
    PROCESS_COVARIANCE,
    REQUIREMENT,
    STEPS,
    UPPER,
    VARIANTS,
    AGVTrace,
    Variant,
    _variant,
    initial_carry,
    measurement,
    measurement_jacobian,
    simulate,
    step,
)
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

    # `simulate` is captured (a closure cell), not read as a global: the problem's fingerprint
    # hashes the files of the functions a simulator captures, and so counts model.py's code.
    simulator = simulate

    def simulate_variant(theta: Design, phi: Exogenous) -> AGVTrace:
        return simulator(theta, phi, flags)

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
