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
    """What one iteration reached: handed to callbacks and kept in `OptimizeResult.history`.

    Attributes:
        iteration: the iteration's number, from 1.
        objective: the risk at the iteration's design, on the sample set.
        mean: the mean cost there.
        variance: the unbiased variance of the cost there.
        gradient_norm: the Euclidean norm of the objective's gradient.
        evaluations: objective evaluations so far.
        elapsed: seconds since the run started (a resumed run's replayed ones included).
        terms: each term of the risk unweighted, by its text (`{"mean": ..., "variance": ...}`
            for the default risk).
        start: which start the iteration belongs to (0: the given design; see `starts`).
    """

    iteration: int
    objective: float
    mean: float
    variance: float
    gradient_norm: float
    evaluations: int
    elapsed: float
    terms: dict[str, float] = dataclasses.field(default_factory=dict)
    start: int = 0

    def to_dict(self) -> dict[str, float]:
        """The record as a flat dict (a row of `history.csv`): the fields, then each risk term
        that is not already a column (the mean and the variance of the cost are).

        Example:
            >>> terms = {"mean": 2.0, "cvar(0.9)": 4.0}
            >>> record = IterationRecord(1, 2.5, 2.0, 1.0, 0.1, 3, 0.2, terms)
            >>> list(record.to_dict())[-2:]
            ['elapsed', 'cvar(0.9)']
        """
        row: dict[str, float] = {
            field.name: getattr(self, field.name)
            for field in dataclasses.fields(self)
            if field.name not in ("terms", "start")
        }
        row.update({name: value for name, value in self.terms.items() if name not in _COLUMNS})
        return row


_COLUMNS = ("mean", "variance")
"""The risk terms that `IterationRecord` has as fields of its own: the mean and the variance of
the cost."""


@dataclasses.dataclass(frozen=True)
class OptimizeResult:
    """The outcome of `assay.optimize`.

    Attributes:
        design: the optimized design, with the structure of the initial one.
        objective: the risk (`risk`) at `design`, on the optimization's samples.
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
        settings: samples, risk and the other options the run used.
        risk: the text of the risk minimized (`assay.risk.parse_risk` reads it back).
        terms: each term of the risk unweighted at `design`, by its text.
        initial_terms: the same at the initial design.
        held_out: for a risk with a CVaR term, `{"initial": ..., "optimized": ...}`, each the
            objective and the terms on a held-out sample set of the same size (None otherwise):
            a tail term much lower in-sample than held out has fitted the sample set.
        starts: with `optimize(starts=K)`, every start's own result (start 0 from the given
            design), each with empty `starts`; this result is the best one's, with the given
            design's initial figures. Empty for a single start.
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
    settings: dict[str, Any]
    risk: str
    terms: dict[str, float]
    initial_terms: dict[str, float]
    held_out: dict[str, dict[str, float]] | None
    starts: tuple[OptimizeResult, ...]


def start_as_run(starts: tuple[OptimizeResult, ...], index: int, **run: Any) -> OptimizeResult:
    """Start `index`'s result as the result of the whole multi-start run.

    The design and what describes it (objective, mean, variance, terms, status, iterations,
    history) are the start's; the initial figures are the given design's (start 0's); `starts`
    holds every start; `run` sets the run's own fields (its message, times, settings).

    Example:
        >>> import dataclasses
        >>> result = assay.optimize(toy_problem, key=jax.random.key(0), samples=8, starts=2)
        >>> run = start_as_run(result.starts, 1, message="start 1")
        >>> run.objective == result.starts[1].objective, run.initial_mean == result.initial_mean
        (True, True)
    """
    given = starts[0]
    return dataclasses.replace(
        starts[index],
        initial_objective=given.initial_objective,
        initial_mean=given.initial_mean,
        initial_variance=given.initial_variance,
        initial_terms=given.initial_terms,
        starts=starts,
        **run,
    )
