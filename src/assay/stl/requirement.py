"""A requirement on a problem's runs: an STL formula over the signals read off its trace.

`Requirement` joins a formula (`assay.stl.parse` text or a formula value) with the function that
turns one simulation's trace into named signals and the signals' time step. It then plugs into
a design problem in each place a scalar function of a run does:

- a metric to certify, as `violation` (the negative robustness: the certificate bounds the
  largest value, and a requirement is worst where its robustness is lowest), with
  `DesignProblem.with_metrics(requirement=req.violation)`;
- a cost or risk term, as `robustness` or `violation` inside the cost;
- constraints `robustness >= margin` on a fixed set of runs, for SLSQP and trust-constr
  (`Requirement.constrain`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, cast

import jax
import jax.numpy as jnp

from assay._types import Design, Key, Scalar, Trace
from assay.stl.formula import Formula
from assay.stl.parse import parse
from assay.stl.robustness import robustness

if TYPE_CHECKING:
    from assay.problem import DesignProblem

__all__ = ["Requirement"]

Signals = Callable[[Trace], Mapping[str, Any]]
"""`signals(trace) -> {name: array over time}`: what a requirement reads off one run's trace."""


@dataclasses.dataclass(frozen=True, eq=False)
class Requirement:
    """An STL formula over the signals of a run: its robustness, as metric, cost or constraint.

    Args:
        formula: a formula value (`assay.stl.always[0, 3](signal("x") > 0.2)`) or its text
            (`"G[0,3](x > 0.2)"`, parsed with `assay.stl.parse`).
        signals: `signals(trace) -> {name: array}` for one run: each signal's samples over time
            (sample i at time i * dt), as arrays with time as the last axis.
        dt: the signals' time step, in the time units of the formula's intervals.
        smooth: `None` (exact robustness, min and max) or the temperature of the smooth
            robustness (`assay.stl.robustness`), for gradients that see every sample.

    Raises:
        ValueError: the text does not parse, the formula has no temporal operator (it would
            read only the first sample of every run: write `G(...)` to require it throughout
            the run), `dt` is not a positive number, or `smooth` is not a positive temperature.

    Example:
        >>> from assay import stl
        >>> req = stl.Requirement(
        ...     "G(height > 0.5)", signals=lambda trace: {"height": trace}, dt=0.1
        ... )
        >>> round(float(req.robustness(jnp.array([1.0, 0.75, 2.0]))), 6)
        0.25
        >>> round(float(req.violation(jnp.array([1.0, 0.75, 2.0]))), 6)
        -0.25
    """

    formula: Formula | str
    signals: Signals
    dt: float
    smooth: float | None = None
    text: str = dataclasses.field(init=False)

    def __post_init__(self) -> None:
        formula = parse(self.formula) if isinstance(self.formula, str) else self.formula
        if not isinstance(formula, Formula):
            raise ValueError(
                'a requirement\'s formula must be STL text ("G[0,3](clearance > 0.2)") or an '
                f"assay.stl formula, got {type(self.formula).__name__}"
            )
        if not formula.temporal:
            raise ValueError(
                f"the requirement {formula} has no temporal operator, so it reads only the "
                f"first sample of each run; write G({formula}) to require it throughout the "
                f"run, or F({formula}) to require it at some time"
            )
        if not callable(self.signals):
            raise ValueError(
                "a requirement's signals must be a function trace -> {name: array over time}, "
                f"got {type(self.signals).__name__}"
            )
        dt = self.dt
        if isinstance(dt, bool) or not isinstance(dt, int | float) or not math.isfinite(dt):
            raise ValueError(f"dt must be a positive number (the signals' time step), got {dt!r}")
        if dt <= 0:
            raise ValueError(f"dt must be a positive number (the signals' time step), got {dt!r}")
        smooth = self.smooth
        if smooth is not None and (
            isinstance(smooth, bool)
            or not isinstance(smooth, int | float)
            or not math.isfinite(smooth)
            or smooth <= 0
        ):
            raise ValueError(
                f"smooth must be None (exact robustness) or a positive temperature, got {smooth!r}"
            )
        object.__setattr__(self, "formula", formula)
        object.__setattr__(self, "dt", float(dt))
        # The whole formula as text: what a fingerprint of the problem records of it.
        object.__setattr__(self, "text", str(formula))

    def robustness(self, trace: Trace) -> Scalar:
        """The formula's robustness on one run's trace at time 0 (positive: it holds)."""
        signals = self.signals(trace)
        if not isinstance(signals, Mapping):
            raise ValueError(
                "a requirement's signals function must return a mapping from signal names to "
                f"arrays over time, got {type(signals).__name__}"
            )
        formula = cast(Formula, self.formula)  # parsed in __post_init__
        return robustness(formula, signals, self.dt, smooth=self.smooth)

    def violation(self, trace: Trace) -> Scalar:
        """The negative robustness: the metric a certificate bounds (larger is worse; > 0 fails)."""
        return -self.robustness(trace)

    def constrain(
        self, problem: DesignProblem, *, key: Key, runs: int = 64, margin: float = 0.0
    ) -> DesignProblem:
        """`problem` with constraints `robustness >= margin` on each of a fixed set of runs.

        Common random numbers: the `runs` exogenous draws come from `key` once, here, and every
        design the optimizer tries is simulated on the same draws, one constraint per draw
        (`DesignProblem.with_constraints`; SLSQP and trust-constr honour them). This asks each
        of the sampled runs to meet the requirement, a sample approximation of a chance
        constraint: certify the result to learn how it holds on runs it was not fitted to.
        Exact robustness has kinks where the minimizing sample changes; a `smooth`
        requirement gives the optimizer gradients that see every sample.

        Raises:
            ValueError: `runs` is not a positive integer or `margin` not a finite number.

        Example:
            >>> import numpyro.distributions as dist
            >>> from assay import stl
            >>> req = stl.Requirement("G(x > 0.5)", signals=lambda trace: {"x": trace}, dt=1.0)
            >>> problem = assay.DesignProblem(
            ...     jnp.array([1.0]),
            ...     exogenous={"a": dist.Normal(0.0, 0.1)},
            ...     simulate=lambda theta, phi: theta[0] + phi["a"] * jnp.ones(3),
            ...     cost=lambda trace: jnp.sum(trace**2),
            ... )
            >>> constrained = req.constrain(problem, key=jax.random.key(0), runs=4)
            >>> constrained.constraints(jnp.array([1.0])).shape
            (4,)
        """
        from assay.problem import check_key

        if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
            raise ValueError(f"runs must be a positive integer, got {runs!r}")
        if isinstance(margin, bool) or not isinstance(margin, int | float):
            raise ValueError(f"margin must be a finite number, got {margin!r}")
        if not math.isfinite(margin):
            raise ValueError(f"margin must be a finite number, got {margin!r}")
        problem.with_metrics(requirement=self.violation)  # checks the signals on one trace
        phis = problem.sample_exogenous(check_key(key), runs)

        def margins(theta: Design) -> jax.Array:
            traces = jax.vmap(problem.simulate, in_axes=(None, 0))(theta, phis)
            return jax.vmap(self.robustness)(traces) - jnp.asarray(margin)

        return problem.with_constraints(margins)
