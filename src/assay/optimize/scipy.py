"""The SciPy back-end: L-BFGS-B for box bounds, SLSQP and trust-constr for constraints too."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.optimize

from assay.optimize.evaluator import Evaluator

METHODS = ("L-BFGS-B", "SLSQP", "trust-constr")


def run_scipy(
    evaluator: Evaluator,
    x0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    constraints: tuple[Callable[[np.ndarray], np.ndarray], Callable[[np.ndarray], np.ndarray]]
    | None,
    method: str,
    max_iterations: int,
    tolerance: float | None,
    on_iteration: Callable[[np.ndarray], bool],
) -> dict[str, Any]:
    """Minimize with `scipy.optimize.minimize`, the objective and gradient from `evaluator`.

    `on_iteration(x)` runs after every iteration; returning True stops the run.
    """

    def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
        evaluation = evaluator(x)
        return evaluation.objective, evaluation.gradient

    def callback(intermediate_result: scipy.optimize.OptimizeResult) -> None:
        if on_iteration(np.asarray(intermediate_result.x, dtype=np.float64)):
            raise StopIteration

    bounds = None
    if np.isfinite(lower).any() or np.isfinite(upper).any():
        bounds = scipy.optimize.Bounds(lower, upper)
    scipy_constraints: Any = ()
    if constraints is not None:
        value, jacobian = constraints
        if method == "SLSQP":
            scipy_constraints = [{"type": "ineq", "fun": value, "jac": jacobian}]
        else:
            scipy_constraints = [
                scipy.optimize.NonlinearConstraint(value, 0.0, np.inf, jac=jacobian)
            ]
    with warnings.catch_warnings():
        # trust-constr warns when its quasi-Newton update sees no change in the gradient, which
        # happens at convergence; it is not a failure of the run.
        warnings.filterwarnings("ignore", message="delta_grad == 0.0", category=UserWarning)
        result = scipy.optimize.minimize(
            fun,
            x0,
            jac=True,
            method=method,
            bounds=bounds,
            constraints=scipy_constraints,
            tol=tolerance,
            callback=callback,
            options={"maxiter": max_iterations},
        )
    return {
        "x": np.asarray(result.x, dtype=np.float64),
        "success": bool(result.success),
        "message": str(result.message),
        "stopped": result.status == 99 or "callback" in str(result.message).lower(),
    }
