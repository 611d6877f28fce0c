"""Signal temporal logic: requirements on traces, and their robustness.

Write a requirement with the Python builders or the text syntax, then measure how well a
sampled trace meets it (positive: met, by that margin; negative: violated):

    >>> from assay.stl import parse, robustness, signal, always, eventually
    >>> phi = always[0, 1](signal("clearance") > 0.2) & eventually[0, 1.5](
    ...     signal("goal_distance") < 0.1
    ... )
    >>> phi == parse("G[0,1](clearance > 0.2) & F[0,1.5](goal_distance < 0.1)")
    True
    >>> trace = {"clearance": jnp.array([0.5, 0.4, 0.3, 0.9]),
    ...          "goal_distance": jnp.array([1.0, 0.6, 0.3, 0.05])}
    >>> robustness(phi, trace, dt=0.5)
    Array(0.05, dtype=float64)

`Requirement` joins a formula with the function that reads the signals off a problem's trace:
a metric to certify, a cost term or constraints (docs/stl.md).

docs/stl.md describes the language, the semantics and the smooth mode.
"""

from assay.stl.builders import Signal, always, eventually, signal, until
from assay.stl.formula import (
    Always,
    And,
    Eventually,
    Formula,
    Interval,
    Not,
    Or,
    Predicate,
    Until,
    implies,
)
from assay.stl.parse import parse
from assay.stl.requirement import Requirement
from assay.stl.robustness import robustness, smooth_error_bound

__all__ = [
    "Always",
    "And",
    "Eventually",
    "Formula",
    "Interval",
    "Not",
    "Or",
    "Predicate",
    "Requirement",
    "Signal",
    "Until",
    "always",
    "eventually",
    "implies",
    "parse",
    "robustness",
    "signal",
    "smooth_error_bound",
    "until",
]
