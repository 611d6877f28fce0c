"""L-BFGS-B: SciPy's limited-memory quasi-Newton method for box bounds, the default method."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import numpy as np

from assay.optimize.evaluator import Evaluator
from assay.optimize.result import Status
from assay.optimize.scipy import SciPyMethod


@dataclasses.dataclass(frozen=True)
class LBFGSB(SciPyMethod):
    """L-BFGS-B (`method="L-BFGS-B"`): box bounds only; a problem with constraints needs
    `SLSQP` or `TrustConstr`.

    Attributes:
        tolerance: SciPy's `tol` (None: its default).
        scale: "auto" (each parameter in units of its typical size) or None (the design's own
            units); see `SciPyMethod`.

    A run whose line search found no further decrease after improving on the initial design
    ends `Status.STALLED` (typical of a non-smooth objective); without an improvement,
    `Status.FAILED`.

    Example:
        >>> method = assay.LBFGSB(tolerance=1e-10, scale=None)
        >>> result = assay.optimize(toy_problem, key=jax.random.key(0), samples=64, method=method)
        >>> result.status, result.settings["tolerance"], result.settings["scale"]
        (<Status.CONVERGED: 'converged'>, 1e-10, None)
    """

    name: ClassVar[str] = "L-BFGS-B"

    def unsuccessful(self, message: str, evaluator: Evaluator, x: np.ndarray) -> Status:
        """`Status.STALLED` when the line search failed (SciPy says so only in its message,
        which starts with "ABNORMAL") at a design better than the initial one; else FAILED."""
        if "ABNORMAL" not in message:
            return Status.FAILED
        final = evaluator.lookup(x) or evaluator(x)
        improved = final.objective < evaluator.log[0].objective
        return Status.STALLED if improved else Status.FAILED
