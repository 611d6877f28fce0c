"""What `assay.optimize` checks before any simulation: its arguments, the risk, the metrics.

Each check raises a `ValueError` that says what was given and what is allowed.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import numpy as np

from assay.objective import GRADIENTS
from assay.problem import DesignProblem
from assay.risk import Risk, from_variance_weight, parse_risk


def check_arguments(
    problem: DesignProblem,
    samples: int,
    gradient: str,
    max_iterations: int,
    starts: int,
) -> None:
    """The problem's type, the gradient's name and the counts `optimize` takes.

    Example:
        >>> check_arguments(toy_problem, 16, "ad", 100, 1)
        >>> try:
        ...     check_arguments(toy_problem, 16, "ad", 100, 0)
        ... except ValueError as error:
        ...     print(error)
        starts must be a positive integer (1: the given design alone), got 0
    """
    if not isinstance(problem, DesignProblem):
        raise ValueError(f"problem must be an assay.DesignProblem, got {type(problem).__name__}")
    if gradient not in GRADIENTS:
        raise ValueError(f"gradient must be one of {list(GRADIENTS)}, got {gradient!r}")
    if not isinstance(samples, int | np.integer) or samples < 1:
        raise ValueError(f"samples must be a positive integer, got {samples!r}")
    if not isinstance(max_iterations, int | np.integer) or max_iterations < 1:
        raise ValueError(f"max_iterations must be a positive integer, got {max_iterations!r}")
    if isinstance(starts, bool) or not isinstance(starts, int | np.integer) or starts < 1:
        raise ValueError(
            f"starts must be a positive integer (1: the given design alone), got {starts!r}"
        )


def objective_risk(
    problem: DesignProblem, samples: int, risk: Risk | str | None, variance_weight: float | None
) -> Risk:
    """The risk to minimize, from `risk` or its shorthand `variance_weight`, checked against the
    problem and the sample set's size.

    Example:
        >>> print(objective_risk(toy_problem, 16, None, 0.5))
        mean + 0.5*variance
    """
    if risk is not None and variance_weight is not None:
        raise ValueError(
            f"give risk or variance_weight, not both (got risk={str(risk)!r} and "
            f"variance_weight={variance_weight!r}): variance_weight=w is "
            "risk=mean() + w * variance()"
        )
    if variance_weight is not None:
        if (
            isinstance(variance_weight, bool)
            or not isinstance(variance_weight, int | float | np.integer | np.floating)
            or not math.isfinite(variance_weight)
            or variance_weight < 0
        ):
            raise ValueError(
                f"variance_weight must be a finite number >= 0, got {variance_weight!r}"
            )
        risk = from_variance_weight(float(variance_weight))
    elif risk is None:
        risk = from_variance_weight(0.1)
    elif isinstance(risk, str):
        risk = parse_risk(risk)
    elif not isinstance(risk, Risk):
        raise ValueError(
            "risk must be an assay.risk.Risk (mean() + 0.1 * variance()) or its text "
            f'("mean + 0.1*variance"), got {type(risk).__name__}'
        )
    risk.check(problem)
    risk.check_samples(samples)
    return risk


def check_metrics_are_scalars(problem: DesignProblem, phis: Any, risk: Risk) -> None:
    """Each metric the objective reads (the cost and the risk's) returns a scalar per run, on
    the first run of `phis` at the problem's design.

    Example:
        >>> phis = toy_problem.sample_exogenous(jax.random.key(0), 2)
        >>> check_metrics_are_scalars(toy_problem, phis, objective_risk(toy_problem, 2, None, None))
    """
    phi = jax.tree_util.tree_map(lambda leaf: leaf[0], phis)
    try:
        trace = jax.eval_shape(lambda: problem.simulate(problem.design, phi))
    except Exception as error:
        raise ValueError(
            f"simulating the initial design failed: {type(error).__name__}: {error}"
        ) from error
    for name in sorted({"cost", *risk.metrics}, key=lambda name: (name != "cost", name)):
        try:
            shape = jax.eval_shape(problem.metric(name), trace).shape
        except Exception as error:
            raise ValueError(
                f"metric {name!r} failed on the initial design's trace: "
                f"{type(error).__name__}: {error}"
            ) from error
        if shape != ():
            what = "cost" if name == "cost" else f"metric {name!r} (read by the risk)"
            raise ValueError(f"{what} must return a scalar, got an array of shape {shape}")
