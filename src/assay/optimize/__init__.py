"""Robust design optimization (paper Sec. IV) of a risk of the cost, one entry function.

`optimize` (`assay.optimize.driver`) minimizes a risk of the cost and metrics over a sample set
with one of the methods here; its result is an `OptimizeResult` (`assay.optimize.result`).
"""

from __future__ import annotations

from assay.optimize.adam import Adam
from assay.optimize.choice import CONSTRAINED_METHODS, METHODS
from assay.optimize.cmaes import CMAES
from assay.optimize.driver import optimize
from assay.optimize.evaluator import NonFiniteObjectiveError
from assay.optimize.held_out import HELD_OUT_FOLD, held_out_figures
from assay.optimize.lbfgsb import LBFGSB
from assay.optimize.method import Method, Minimization
from assay.optimize.result import IterationRecord, OptimizeResult, Outcome, Status
from assay.optimize.slsqp import SLSQP
from assay.optimize.trust_constr import TrustConstr

__all__ = [
    "CMAES",
    "CONSTRAINED_METHODS",
    "HELD_OUT_FOLD",
    "LBFGSB",
    "METHODS",
    "SLSQP",
    "Adam",
    "IterationRecord",
    "Method",
    "Minimization",
    "NonFiniteObjectiveError",
    "OptimizeResult",
    "Outcome",
    "Status",
    "TrustConstr",
    "held_out_figures",
    "optimize",
]
