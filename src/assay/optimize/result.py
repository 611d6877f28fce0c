"""What an optimization reaches: each back-end's typed `Outcome`, its `Status`, and the one
`OptimizeResult` that `assay.optimize` returns for every method."""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import numpy as np

from assay._types import Design


class Status(enum.StrEnum):
    """Why an optimization ended.

    A string enum: a status equals its value (`Status.CONVERGED == "converged"`), and JSON
    (`optimize.json`, `summary.json`, a sweep's store) holds the value, so files written
    before the enum existed read back as the same statuses (`Status("stalled")`).

    Members:
        CONVERGED: the method's convergence test passed. Adam has none: it took every step it
            was given (`max_iterations`).
        MAX_ITERATIONS: the iteration limit came first.
        STALLED: L-BFGS-B's line search found no further decrease after improving on the
            initial design, typical of a non-smooth objective.
        STOPPED: the callback returned True.
        INTERRUPTED: Ctrl-C; the result holds the best design evaluated so far.
        FAILED: the method stopped for another reason; its message says which.

    Example:
        >>> import json
        >>> Status("stalled") is Status.STALLED
        True
        >>> json.dumps({"status": Status.CONVERGED}), f"{Status.MAX_ITERATIONS}"
        ('{"status": "converged"}', 'max_iterations')
    """

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    STALLED = "stalled"
    STOPPED = "stopped"
    INTERRUPTED = "interrupted"
    FAILED = "failed"


@dataclasses.dataclass(frozen=True)
class Outcome:
    """What one back-end's run reached: `Method.run` returns it to `assay.optimize`.

    Attributes:
        design: the flat design the run ended at, float64, in the design's own units.
        status: why the run ended.
        message: the back-end's own words (SciPy's message, say).

    Example:
        >>> Outcome(np.array([0.5]), Status.MAX_ITERATIONS, "iteration limit").status
        <Status.MAX_ITERATIONS: 'max_iterations'>
    """

    design: np.ndarray
    status: Status
    message: str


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
        success: whether the status is `Status.CONVERGED`.
        status: why the run ended, a `Status` (a string enum: `"converged"`,
            `"max_iterations"`, `"stalled"`, `"stopped"`, `"interrupted"` or `"failed"`).
        message: the method's own words.
        history: one `IterationRecord` per iteration.
        compile_time: seconds spent compiling the objective and gradient.
        run_time: seconds from start to result, compilation included.
        method: the name of the method that ran (`"L-BFGS-B"`, `"adam"`, ...); its options are
            in `settings`.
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
    status: Status
    message: str
    history: tuple[IterationRecord, ...]
    compile_time: float
    run_time: float
    method: str
    gradient: str
    settings: dict[str, Any] = dataclasses.field(default_factory=dict)
