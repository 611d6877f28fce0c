"""`FailureProbability`: the probability that a metric exceeds a threshold, with its interval."""

from __future__ import annotations

from dataclasses import dataclass

from assay.certify.records import Record

__all__ = ["FailureProbability"]


@dataclass(frozen=True)
class FailureProbability(Record):
    """The probability that a run's metric is above a threshold, with an interval.

    Attributes:
        estimate: the estimated probability P(metric > threshold).
        lower: the interval's lower end.
        upper: the interval's upper end.
        confidence: the interval's two-sided confidence level.
        exact: whether the interval is exact (Clopper-Pearson, `"mc"`) rather than approximate
            (asymptotically normal from the weights, `"is"`; the coefficient of variation of
            subset simulation, `"subset"`).
        simulations: the simulations run.
        method: `"mc"`, `"is"` or `"subset"`.
        metric: the metric's name.
        threshold: the threshold a failure is above.
        failures: the failures counted (`"mc"`), or among the estimate's draws from the
            proposal, fitting excluded (`"is"`); `None` for `"subset"`, whose estimate is a
            product of conditional fractions, not a count.
        effective_sample_size: the number of crude Monte Carlo runs whose estimate would have
            the same variance: `simulations` for `"mc"`, (1 - p) / (p δ²) for `"subset"` (δ
            its coefficient of variation); undefined (NaN) when the estimate is 0. For `"is"`,
            Kish's (Σ w)² / Σ w² over the failing draws' weights: the equally weighted
            failures they are worth (0 when none failed).
        coefficient_of_variation: the estimate's estimated standard deviation over its value
            (infinite when the estimate is 0).
        levels: subset simulation's intermediate thresholds, increasing, or the cross-entropy
            levels that fitted the proposal of `"is"` (the last is the threshold when
            reached); empty for `"mc"`.
        conditional: subset simulation's conditional probabilities: P(metric > levels[0]),
            P(metric > levels[i] | metric > levels[i - 1]), and last P(metric > threshold |
            metric > levels[-1]); their product is the estimate (empty for `"mc"`
            and `"is"`).
        acceptance: the Markov chains' acceptance rate at each level (empty for `"mc"` and
            `"is"`).
        reached: for `"is"`, whether the proposal's fitting reached the threshold; for
            `"subset"`, whether the last level's samples include failures; `False` when subset
            simulation ran out of levels or its levels stopped rising before any sample
            failed (the estimate is then 0, and `upper` is the approximate upper end for the
            probability of exceeding the last level, which bounds the failure probability).

    Example:
        >>> result = FailureProbability(0.01, 0.005, 0.02, 0.95, True, 1000, "mc", "cost", 1.0,
        ...                             10, 1000.0, 0.31)
        >>> result.to_dict()["upper"]
        0.02
    """

    estimate: float
    lower: float
    upper: float
    confidence: float
    exact: bool
    simulations: int
    method: str
    metric: str
    threshold: float
    failures: int | None
    effective_sample_size: float
    coefficient_of_variation: float
    levels: tuple[float, ...] = ()
    conditional: tuple[float, ...] = ()
    acceptance: tuple[float, ...] = ()
    reached: bool = True
