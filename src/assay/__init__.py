"""assay: design robotic systems with exact gradients, then certify them.

The public API is re-exported here; see the README for a tour.
"""

from assay.optimize import IterationRecord, NonFiniteObjectiveError, OptimizeResult, optimize
from assay.problem import DesignProblem

__version__ = "0.1.0"

__all__ = [
    "DesignProblem",
    "IterationRecord",
    "NonFiniteObjectiveError",
    "OptimizeResult",
    "__version__",
    "optimize",
]
