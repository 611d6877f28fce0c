"""`FailureQuery`: what every method of `failure_probability` is asked, checked once.

`failure_probability` checks the problem, design, key, metric, threshold and confidence and
hands them to the method as one `FailureQuery`; the method adds only its own options, and
`FailureQuery.result` fills the fields every `FailureProbability` repeats from the question.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from assay._types import Design, Key
from assay.failure.result import FailureProbability
from assay.problem import DesignProblem

__all__ = ["FailureQuery", "intermediate_level"]


@dataclass(frozen=True)
class FailureQuery:
    """How likely is a run of `design` to have its `metric` above `threshold`?

    Attributes:
        problem: the design problem.
        design: the design to simulate (checked: its shape, finite, inside its bounds).
        key: the random key every draw of the method comes from.
        metric: `"cost"` or a name in `problem.metrics`.
        threshold: a failure is a run whose metric is above this finite number.
        confidence: the interval's two-sided confidence, in (0, 1).

    Example:
        >>> query = FailureQuery(toy_problem, jnp.array([1.0]), jax.random.key(0), "cost",
        ...                      2.0, 0.95)
        >>> query.result("mc", estimate=0.1, lower=0.05, upper=0.2, exact=True,
        ...              simulations=100, failures=10, effective_sample_size=100.0,
        ...              coefficient_of_variation=0.3).threshold
        2.0
    """

    problem: DesignProblem
    design: Design
    key: Key
    metric: str
    threshold: float
    confidence: float

    def result(self, method: str, **fields: Any) -> FailureProbability:
        """The `FailureProbability` that `method` found: `fields` and this question's."""
        return FailureProbability(
            method=method,
            metric=self.metric,
            threshold=self.threshold,
            confidence=self.confidence,
            **fields,
        )


def intermediate_level(values: np.ndarray, above: int) -> float:
    """The level that `above` of `values` exceed: midway between the `above`-th largest value
    and the next one, as multilevel methods (subset simulation, the cross-entropy fitting)
    choose each intermediate threshold.

    Example:
        >>> intermediate_level(np.array([0.1, 0.4, 0.2, 0.9, 0.3]), 2)
        0.35
    """
    ordered = np.sort(np.asarray(values).reshape(-1))[::-1]
    return float(0.5 * (ordered[above - 1] + ordered[min(above, ordered.size - 1)]))
