"""trust-constr: SciPy's trust-region interior-point method, for box bounds and constraints."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
import scipy.optimize

from assay.optimize.scipy import SciPyMethod


@dataclasses.dataclass(frozen=True)
class TrustConstr(SciPyMethod):
    """trust-constr (`method="trust-constr"`): box bounds and `problem.constraints`.

    An interior-point method: it stops strictly inside the feasible set, at a distance set by
    its barrier parameter, where `SLSQP` lands on an active constraint.

    Attributes:
        tolerance: SciPy's `tol` (None: its default).
        scale: "auto" (each parameter in units of its typical size) or None (the design's own
            units); see `SciPyMethod`.

    Example:
        >>> assay.TrustConstr(tolerance=1e-10)
        TrustConstr(tolerance=1e-10, scale='auto')
        >>> assay.TrustConstr.name, assay.TrustConstr.constrained
        ('trust-constr', True)
    """

    name: ClassVar[str] = "trust-constr"
    constrained: ClassVar[bool] = True
    # Its quasi-Newton update warns when it sees no change in the gradient, which happens at
    # convergence; it is not a failure of the run.
    ignored_warnings: ClassVar[tuple[str, ...]] = ("delta_grad == 0.0",)

    def scipy_constraints(
        self,
        value: Callable[[np.ndarray], np.ndarray],
        jacobian: Callable[[np.ndarray], np.ndarray],
    ) -> Any:
        """trust-constr's form: a `NonlinearConstraint` with bounds [0, inf)."""
        return [scipy.optimize.NonlinearConstraint(value, 0.0, np.inf, jac=jacobian)]
