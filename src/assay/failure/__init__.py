"""How likely a design is to fail: the probability that a metric exceeds a threshold.

`failure_probability` (probability.py) checks its arguments and runs the method asked for:
crude Monte Carlo with an exact interval (monte_carlo.py) or subset simulation with an
approximate one (subset.py, over the unconstrained coordinates of unconstrained.py); both
return a `FailureProbability` (result.py).
"""

from assay.failure.probability import METHODS, failure_probability
from assay.failure.result import FailureProbability

__all__ = ["METHODS", "FailureProbability", "failure_probability"]
