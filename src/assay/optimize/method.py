"""What every optimizer method is: a small frozen value of its own options that runs a back-end.

`assay.optimize` does the work every method shares (drawing the sample set, compiling the
objective, the evaluation log and checkpoint, the history, the result) and hands a `Method` the
rest: the iterations. Each method lives in a file of its own (`lbfgsb.py`, `slsqp.py`,
`trust_constr.py`, `adam.py`, `cmaes.py`); a new back-end is one more frozen dataclass that
subclasses `Method`.
"""

from __future__ import annotations

import abc
import dataclasses
import math
import numbers
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from assay.optimize.evaluator import Evaluator
from assay.optimize.result import Outcome

Constraints = tuple[Callable[[np.ndarray], np.ndarray], Callable[[np.ndarray], np.ndarray]]
"""The problem's constraints `c(x) >= 0` on the flat float64 design: (value, Jacobian)."""

OnIteration = Callable[[np.ndarray], bool]
"""Called with the flat design after every iteration; returning True stops the run."""


@dataclasses.dataclass(frozen=True)
class Minimization:
    """What `assay.optimize` hands a method to minimize.

    Attributes:
        evaluator: the objective and its gradient at a flat design (`evaluator(x, step)`),
            with the log of every evaluation; `evaluator.log[0]` is the one at `x0`.
        x0: the initial flat design, float64.
        lower: the lower bound of each entry (`-inf` where unbounded).
        upper: the upper bound of each entry (`inf` where unbounded).
        constraints: the problem's constraints; None for a problem without any, and always
            for a method that is not `constrained`.
        max_iterations: the most iterations to take.
        on_iteration: called with the design after every iteration; True stops the run.
    """

    evaluator: Evaluator
    x0: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    constraints: Constraints | None
    max_iterations: int
    on_iteration: OnIteration


def is_positive_number(value: object) -> bool:
    """Whether a method's option is a finite real number > 0 (a bool is not a number here).

    Example:
        >>> is_positive_number(0.05), is_positive_number(0), is_positive_number(True)
        (True, False, False)
    """
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        return False
    number = float(value)
    return math.isfinite(number) and number > 0


class Method(abc.ABC):
    """An optimizer method and its options, as a value `assay.optimize(method=...)` takes.

    Subclasses are frozen dataclasses whose fields are the options that belong to that method
    only (`Adam(learning_rate, resample)`; `LBFGSB(tolerance, scale)`).

    Attributes:
        name: the name `assay optimize --method` and `RunConfig.method` use for the method
            with its default options (`"L-BFGS-B"`, `"adam"`, ...).
        constrained: whether the method honours `problem.constraints`.

    Example:
        >>> method = assay.LBFGSB(tolerance=1e-8)
        >>> method.name, method.constrained, method.settings()
        ('L-BFGS-B', False, {'tolerance': 1e-08, 'scale': 'auto'})
    """

    name: ClassVar[str]
    constrained: ClassVar[bool] = False

    @property
    def resamples(self) -> bool:
        """Whether step k draws a fresh sample set from `fold_in(key, k)` (else one fixed set)."""
        return False

    @abc.abstractmethod
    def settings(self) -> dict[str, Any]:
        """The method's options by name, as `OptimizeResult.settings` and the checkpoint record
        them (a checkpoint made with other options is refused). `resample`, `learning_rate`,
        `tolerance` and `scale` keep their places in `settings` (None where a method lacks
        them); any other option follows them."""

    @abc.abstractmethod
    def run(self, task: Minimization) -> Outcome:
        """Minimize `task.evaluator`'s objective from `task.x0`: the design the run ended at,
        why it ended and the back-end's message."""
