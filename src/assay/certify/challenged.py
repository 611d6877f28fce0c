"""`Challenge`: what a failure-mode search against a certificate's end point found.

A certificate whose fitted tail is credibly bounded states an upper confidence limit of the
fitted distribution's end point: a model extrapolation, which a search can refute by finding a
run above it (`assay.failure.challenge`). The record is data only, so that a `Certificate`
can hold it without the certify package importing the failure package.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from jaxtyping import Float

from assay.certify.records import Record
from assay.certify.statement import _number

__all__ = ["Challenge"]


@dataclass(frozen=True)
class Challenge(Record):
    """A search for runs above a certificate's end point, and what it found.

    Attributes:
        threshold: the end point's upper confidence limit that was challenged.
        method: the search's method (`falsify`'s).
        chains: its chains.
        steps: each chain's steps.
        simulations: the simulations it ran.
        found: the distinct draws it found whose metric is above `threshold`.
        refuted: whether it found any: the end point is then refuted.
        worst: the largest metric value found, a slope for a sensitivity certificate (NaN
            when none).
        worst_log_prior: that draw's log prior density (NaN when none).
        worst_draw: that draw's exogenous parameters by name (empty when none); a pair's
            names each varied name twice, `NAME/1` and `NAME/2`
            (`assay.failure.pairs.pair_problem`).

    Example:
        >>> challenge = Challenge(0.44, "mala", 32, 400, 13000, 0, False, float("nan"),
        ...                       float("nan"), {})
        >>> challenge.to_dict()["refuted"]
        False
    """

    threshold: float
    method: str
    chains: int
    steps: int
    simulations: int
    found: int
    refuted: bool
    worst: float
    worst_log_prior: float
    worst_draw: dict[str, Float[np.ndarray, "..."]]

    def sentence(self, units: str = "runs") -> str:
        """What the search found, in a line (the certificate's summary and report show it);
        `units` names what it searched: "runs", or "pairs" for a sensitivity certificate.

        Example:
            >>> found = Challenge(0.44, "mala", 32, 400, 13000, 2, True, 0.47, -190.0, {})
            >>> print(found.sentence().replace("; ", ";\\n"))
            REFUTED: 2 runs above 0.44, the worst at 0.47 (log prior density -190;
            mala, 32 chains x 400 steps, 13,000 simulations)
        """
        search = (
            f"{self.method}, {self.chains} chains x {self.steps} steps, "
            f"{self.simulations:,} simulations"
        )
        if not self.refuted:
            return f"no run above {_number(self.threshold)} found ({search})"
        return (
            f"REFUTED: {self.found:,} {units} above {_number(self.threshold)}, the worst at "
            f"{_number(self.worst)} (log prior density {self.worst_log_prior:.4g}; {search})"
        )
