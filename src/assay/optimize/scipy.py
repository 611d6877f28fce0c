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
    scale: np.ndarray,
) -> dict[str, Any]:
    """Minimize with `scipy.optimize.minimize`, the objective and gradient from `evaluator`.

    SciPy works on y = x / scale (`scale` holds powers of two, so the change of variables is
    exact in floating point); `evaluator` and `on_iteration` see designs x in the user's units.
    `on_iteration(x)` runs after every iteration; returning True stops the run.
    """

    def fun(y: np.ndarray) -> tuple[float, np.ndarray]:
        evaluation = evaluator(y * scale)
        return evaluation.objective, evaluation.gradient * scale

    def callback(intermediate_result: scipy.optimize.OptimizeResult) -> None:
        if on_iteration(np.asarray(intermediate_result.x, dtype=np.float64) * scale):
            raise StopIteration

    bounds = None
    if np.isfinite(lower).any() or np.isfinite(upper).any():
        bounds = scipy.optimize.Bounds(lower / scale, upper / scale)
    scipy_constraints: Any = ()
    if constraints is not None:
        constraint_value, constraint_jacobian = constraints

        def value(y: np.ndarray) -> np.ndarray:
            return constraint_value(y * scale)

        def jacobian(y: np.ndarray) -> np.ndarray:
            return constraint_jacobian(y * scale) * scale[None, :]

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
            x0 / scale,
            jac=True,
            method=method,
            bounds=bounds,
            constraints=scipy_constraints,
            tol=tolerance,
            callback=callback,
            options={"maxiter": max_iterations},
        )
    return {
        "x": np.asarray(result.x, dtype=np.float64) * scale,
        "success": bool(result.success),
        "message": str(result.message),
        "stopped": result.status == 99 or "callback" in str(result.message).lower(),
    }


def automatic_scale(x0: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """A typical size for each design parameter, rounded to a power of two.

    Half the width of the box where both bounds are finite; otherwise |x0_i| (1 where x0_i is 0).
    Optimizing y = x / scale balances the gradient's components, so that a quasi-Newton method's
    first step, whose length is set by the gradient's norm, does not throw a small parameter
    (a speed gain of 0.1 beside beacon positions of order 1) far out of its range.
    """
    width = np.where(np.isfinite(lower) & np.isfinite(upper), (upper - lower) / 2.0, np.nan)
    size = np.where(np.isnan(width), np.abs(x0), width)
    size = np.where(size > 0, size, 1.0)
    return np.exp2(np.round(np.log2(size)))
