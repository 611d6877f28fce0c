"""SLSQP: SciPy's sequential least squares programming, for box bounds and constraints."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from assay.optimize.scipy import SciPyMethod


@dataclasses.dataclass(frozen=True)
class SLSQP(SciPyMethod):
    """SLSQP (`method="SLSQP"`): box bounds and `problem.constraints`, landing on an active
    constraint.

    Attributes:
        tolerance: SciPy's `tol` (None: its default).
        scale: "auto" (each parameter in units of its typical size) or None (the design's own
            units); see `SciPyMethod`.

    Example:
        >>> fenced = assay.DesignProblem(  # J = (θ - 1)^2 with θ <= 1/2
        ...     jnp.array([0.0]), exogenous={"phi": dist.Normal(0.0, 1.0)},
        ...     simulate=lambda theta, phi: theta[0], cost=lambda x: (x - 1.0) ** 2,
        ...     constraints=lambda theta: 0.5 - theta,
        ... )
        >>> result = assay.optimize(
        ...     fenced, key=jax.random.key(0), samples=4, method=assay.SLSQP(tolerance=1e-10)
        ... )
        >>> round(float(result.design[0]), 6)
        0.5
    """

    name: ClassVar[str] = "SLSQP"
    constrained: ClassVar[bool] = True

    def scipy_constraints(
        self,
        value: Callable[[np.ndarray], np.ndarray],
        jacobian: Callable[[np.ndarray], np.ndarray],
    ) -> Any:
        """SLSQP's form: a list of `{"type": "ineq", "fun", "jac"}` dicts."""
        return [{"type": "ineq", "fun": value, "jac": jacobian}]
