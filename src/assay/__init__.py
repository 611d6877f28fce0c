"""assay: design robotic systems with exact gradients, then certify them.

The public API is re-exported here; see the README for a tour. `assay.executors` (where
certification's blocks are simulated: this process, a Ray or a Dask cluster) comes with it.
"""

from assay import executors
from assay._precision import enable_double_precision
from assay.cases import Case
from assay.certify import (
    MLE,
    Bayes,
    BlockMaxima,
    Certificate,
    GEVFit,
    Soundness,
    block_maxima,
    certify,
    coverage_study,
    fit_gev,
    ks_soundness,
    sensitivity,
    slope_maxima,
)
from assay.failure import (
    FailureMode,
    FailureModes,
    FailureProbability,
    Repair,
    challenge,
    failure_probability,
    falsify,
    repair,
)
from assay.optimize import (
    CMAES,
    LBFGSB,
    SLSQP,
    Adam,
    IterationRecord,
    NonFiniteObjectiveError,
    OptimizeResult,
    Status,
    TrustConstr,
    optimize,
)
from assay.problem import DesignProblem

__version__ = "0.1.0"

__all__ = [
    "CMAES",
    "LBFGSB",
    "MLE",
    "SLSQP",
    "Adam",
    "Bayes",
    "BlockMaxima",
    "Case",
    "Certificate",
    "DesignProblem",
    "FailureMode",
    "FailureModes",
    "FailureProbability",
    "GEVFit",
    "IterationRecord",
    "NonFiniteObjectiveError",
    "OptimizeResult",
    "Repair",
    "Soundness",
    "Status",
    "TrustConstr",
    "__version__",
    "block_maxima",
    "certify",
    "challenge",
    "coverage_study",
    "enable_double_precision",
    "executors",
    "failure_probability",
    "falsify",
    "fit_gev",
    "ks_soundness",
    "optimize",
    "repair",
    "sensitivity",
    "slope_maxima",
]
