"""The SciPy bridge every SciPy method shares: options, change of variables, `minimize`, outcome.

`LBFGSB`, `SLSQP` and `TrustConstr` (each in its own file) subclass `SciPyMethod` and add only
what is theirs: how SciPy takes their constraints and how their failures read.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable
from typing import Any, ClassVar, Literal

import numpy as np
import scipy.optimize

from assay.optimize.evaluator import Evaluator
from assay.optimize.method import Method, Minimization, is_positive_number
from assay.optimize.result import Outcome, Status

SCALES = ("auto", None)
"""What `scale` takes: "auto" (typical sizes, `automatic_scale`) or None (the design's units)."""


@dataclasses.dataclass(frozen=True)
class SciPyMethod(Method):
    """The options of a `scipy.optimize.minimize` method, and the run every such method shares.

    SciPy works on y = x / scale; the evaluator and `on_iteration` see designs x in the
    user's units. The objective and gradient come from the evaluator, compiled once.

    Attributes:
        tolerance: SciPy's `tol` (None: the method's own default).
        scale: "auto" optimizes in units of each parameter's typical size (half its box where
            bounded, else |θ0_i|, rounded to a power of two, so the change of variables is
            exact); None optimizes in the design's own units.

    Example:
        >>> sorted(kind.name for kind in SciPyMethod.__subclasses__())
        ['L-BFGS-B', 'SLSQP', 'trust-constr']
        >>> assay.SLSQP(tolerance=1e-9).settings()
        {'tolerance': 1e-09, 'scale': 'auto'}
    """

    tolerance: float | None = None
    scale: Literal["auto"] | None = "auto"

    ignored_warnings: ClassVar[tuple[str, ...]] = ()
    """Messages of SciPy warnings that say nothing is wrong for this method."""

    def __post_init__(self) -> None:
        tolerance = self.tolerance
        if tolerance is not None and not is_positive_number(tolerance):
            raise ValueError(
                f"tolerance must be None (the method's default) or a finite number > 0, "
                f"got {tolerance!r}"
            )
        if self.scale not in SCALES:
            raise ValueError(
                f'scale must be "auto" (typical sizes) or None (the design\'s own units), '
                f"got {self.scale!r}"
            )

    def settings(self) -> dict[str, Any]:
        """The options, by name: `{"tolerance": ..., "scale": ...}`."""
        return {"tolerance": self.tolerance, "scale": self.scale}

    def run(self, task: Minimization) -> Outcome:
        """Minimize with `scipy.optimize.minimize(method=self.name)`; see `Method.run`."""
        evaluator, x0, lower, upper = task.evaluator, task.x0, task.lower, task.upper
        scale = automatic_scale(x0, lower, upper) if self.scale == "auto" else np.ones_like(x0)
        iterations = 0

        def fun(y: np.ndarray) -> tuple[float, np.ndarray]:
            evaluation = evaluator(y * scale)
            return evaluation.objective, evaluation.gradient * scale

        def callback(intermediate_result: scipy.optimize.OptimizeResult) -> None:
            nonlocal iterations
            iterations += 1
            if task.on_iteration(np.asarray(intermediate_result.x, dtype=np.float64) * scale):
                raise StopIteration

        bounds = None
        if np.isfinite(lower).any() or np.isfinite(upper).any():
            bounds = scipy.optimize.Bounds(lower / scale, upper / scale)
        scipy_constraints: Any = ()
        if task.constraints is not None:
            constraint_value, constraint_jacobian = task.constraints

            def value(y: np.ndarray) -> np.ndarray:
                return constraint_value(y * scale)

            def jacobian(y: np.ndarray) -> np.ndarray:
                return constraint_jacobian(y * scale) * scale[None, :]

            scipy_constraints = self.scipy_constraints(value, jacobian)
        with warnings.catch_warnings():
            for message in self.ignored_warnings:
                warnings.filterwarnings("ignore", message=message, category=UserWarning)
            result = scipy.optimize.minimize(
                fun,
                x0 / scale,
                jac=True,
                method=self.name,
                bounds=bounds,
                constraints=scipy_constraints,
                tol=self.tolerance,
                callback=callback,
                options={"maxiter": task.max_iterations},
            )
        x = np.asarray(result.x, dtype=np.float64) * scale
        message = str(result.message)
        if result.status == 99 or "callback" in message.lower():
            status = Status.STOPPED
        elif result.success:
            status = Status.CONVERGED
        elif iterations >= task.max_iterations:
            status = Status.MAX_ITERATIONS
        else:
            status = self.unsuccessful(message, evaluator, x)
        return Outcome(x, status, message)

    def scipy_constraints(
        self,
        value: Callable[[np.ndarray], np.ndarray],
        jacobian: Callable[[np.ndarray], np.ndarray],
    ) -> Any:
        """The constraints `value(y) >= 0` (with their Jacobian) as this method takes them."""
        raise ValueError(f"{self.name} cannot honour constraints")

    def unsuccessful(self, message: str, evaluator: Evaluator, x: np.ndarray) -> Status:
        """The status of a run that neither converged nor ran out of iterations, ending at `x`
        with SciPy's `message`: `Status.FAILED` unless the method reads it otherwise."""
        return Status.FAILED


def automatic_scale(x0: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """A typical size for each design parameter, rounded to a power of two.

    Half the width of the box where both bounds are finite; otherwise |x0_i| (1 where x0_i is 0).
    Optimizing y = x / scale balances the gradient's components, so that a quasi-Newton method's
    first step, whose length is set by the gradient's norm, does not throw a small parameter
    (a speed gain of 0.1 beside beacon positions of order 1) far out of its range.

    Example:
        >>> inf = np.inf
        >>> automatic_scale(np.array([0.1, 3.0]), np.array([-inf, 0.0]), np.array([inf, 4.0]))
        array([0.125, 2.   ])
    """
    width = np.where(np.isfinite(lower) & np.isfinite(upper), (upper - lower) / 2.0, np.nan)
    size = np.where(np.isnan(width), np.abs(x0), width)
    size = np.where(size > 0, size, 1.0)
    return np.exp2(np.round(np.log2(size)))
