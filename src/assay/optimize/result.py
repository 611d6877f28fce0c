"""The one result type every optimization method returns."""

from __future__ import annotations

import dataclasses
from typing import Any

from assay._types import Design


@dataclasses.dataclass(frozen=True)
class IterationRecord:
    """What one iteration reached: handed to callbacks and kept in `OptimizeResult.history`."""

    iteration: int
    objective: float
    mean: float
    variance: float
    gradient_norm: float
    evaluations: int
    elapsed: float

    def to_dict(self) -> dict[str, float]:
        """The record as a flat dict (a row of `history.csv`)."""
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class OptimizeResult:
    """The outcome of `assay.optimize`.

    Attributes:
        design: the optimized design, with the structure of the initial one.
        objective: mean + variance_weight * variance at `design`, on the optimization's samples.
        mean: mean cost at `design`.
        variance: unbiased variance of the cost at `design`.
        initial_objective: the objective at the initial design.
        initial_mean: mean cost at the initial design.
        initial_variance: variance of the cost at the initial design.
        iterations: iterations the method completed.
        evaluations: objective-and-gradient evaluations (replayed ones from a checkpoint included).
        success: whether the method reports convergence.
        status: "converged"; "max_iterations"; "stopped" (by the callback); "interrupted"
            (Ctrl-C); "stalled" (L-BFGS-B's line search found no further decrease after
            improving on the initial design, typical of a non-smooth objective); or "failed".
        message: the method's own words.
        history: one `IterationRecord` per iteration.
        compile_time: seconds spent compiling the objective and gradient.
        run_time: seconds from start to result, compilation included.
        method: the method that ran.
        gradient: "ad" or "fd".
        settings: samples, variance weight and the other options the run used.
    """

    design: Design
    objective: float
    mean: float
    variance: float
    initial_objective: float
    initial_mean: float
    initial_variance: float
    iterations: int
    evaluations: int
    success: bool
    status: str
    message: str
    history: tuple[IterationRecord, ...]
    compile_time: float
    run_time: float
    method: str
    gradient: str
    settings: dict[str, Any] = dataclasses.field(default_factory=dict)
