"""How likely a design is to fail: the probability that a metric exceeds a threshold.

`failure_probability` (probability.py) checks its arguments, asks them as one `FailureQuery`
(query.py) and runs the method asked for: crude Monte Carlo with an exact interval
(monte_carlo.py), importance sampling with a cross-entropy proposal (importance.py) or subset
simulation (subset.py), both with approximate ones and over the standard-normal coordinates of
standard_normal.py; each returns a `FailureProbability` (result.py). `falsify` (falsify.py)
searches for failures that are likely under the prior with BlackJAX's chains and returns
`FailureModes` (modes.py). `repair` (repair.py) alternates that search with a design step
against the failures found, and checks the design before and after; `challenge`
(challenge.py) searches for runs above a certificate's end point.
"""

from assay.failure.challenge import challenge
from assay.failure.falsify import falsify
from assay.failure.modes import FailureMode, FailureModes
from assay.failure.probability import METHODS, failure_probability
from assay.failure.repair import Repair, RepairCheck, RepairRound, repair
from assay.failure.result import FailureProbability

__all__ = [
    "METHODS",
    "FailureMode",
    "FailureModes",
    "FailureProbability",
    "Repair",
    "RepairCheck",
    "RepairRound",
    "challenge",
    "failure_probability",
    "falsify",
    "repair",
]
