"""Progress and results of long work for people: a bar on a terminal, plain lines in a log,
nothing when quiet, and a design shown by its entries' names.

Library functions report progress through callbacks (`progress(done, total)` for sampling,
`callback(record)` for optimization) or `logging`; this module turns those into what a person
sees, and is used by the command line only.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

if TYPE_CHECKING:
    from assay._types import Design
    from assay.problem import DesignProblem

logger = logging.getLogger("assay.progress")

AT_BOUND_TOLERANCE = 1e-6
"""An entry ended at a bound when it lies within this fraction of its box's width of it (of
max(1, |bound|) when its other side is open). L-BFGS-B stops exactly on an active bound; SLSQP,
trust-constr and Adam stop near it, within their own tolerances (1e-8 to 1e-6 relative), and a
design a millionth of its range inside a bound is held by that bound for every practical use."""


def _duration(seconds: float) -> str:
    seconds = max(0.0, seconds)
    if seconds < 60:
        return f"{seconds:.0f} s"
    minutes, seconds = divmod(int(seconds), 60)
    if minutes < 60:
        return f"{minutes} min {seconds:02d} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min"


class SimulationProgress:
    """A `progress(done, total)` callback for sampling, one per stage.

    On a terminal it draws a tqdm bar (simulations, rate, time left); elsewhere it logs a line
    at most every `interval` seconds and at the end, with the same figures.

    Args:
        stage: what is being sampled, e.g. "certify optimized".
        stream: where a bar goes: "stderr" (the process's standard error when the reporter is
            made), a stream, or None (log lines only).
        interval: seconds between log lines when not on a terminal.
        clock: the time source (tests pass a fake one).

    Example:
        >>> report = SimulationProgress("certify", stream=None)
        >>> report(0, 1000); report(500, 1000); report(1000, 1000)
    """

    def __init__(
        self,
        stage: str,
        stream: TextIO | str | None = "stderr",
        interval: float = 10.0,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.stage = stage
        if isinstance(stream, str):
            if stream != "stderr":
                raise ValueError(f'stream must be "stderr", a stream or None, got {stream!r}')
            stream = sys.stderr
        self._stream = stream
        self._interval = interval
        self._clock = clock
        self._start: tuple[float, int] | None = None
        self._last_line = -float("inf")
        self._bar: Any = None
        self._terminal = bool(stream is not None and getattr(stream, "isatty", lambda: False)())

    def line(self, done: int, total: int) -> str:
        """The status line: simulations done, rate and time left.

        The rate counts from the first report (sampling reports once before its first chunk),
        so simulations resumed from a store or done before this reporter existed do not count.
        """
        now = self._clock()
        started, done_before = self._start if self._start is not None else (now, done)
        elapsed = now - started
        rate = (done - done_before) / elapsed if elapsed > 0 else 0.0
        left = (total - done) / rate if rate > 0 else float("inf")
        remaining = _duration(left) if left != float("inf") else "unknown"
        return (
            f"{self.stage}: {done:,} of {total:,} simulations, {rate:,.0f} per second, "
            f"{remaining} left"
        )

    def __call__(self, done: int, total: int) -> None:
        if self._terminal:
            self._draw(done, total)
            return
        now = self._clock()
        if self._start is None:
            self._start = (now, done)
            if done < total:
                return
        if done >= total or now - self._last_line >= self._interval:
            self._last_line = now
            logger.info("%s", self.line(done, total))

    def _draw(self, done: int, total: int) -> None:
        from tqdm import tqdm

        if self._bar is None:
            self._bar = tqdm(
                total=total,
                initial=done,
                desc=self.stage,
                unit="sim",
                unit_scale=True,
                file=self._stream,
            )
        self._bar.update(done - self._bar.n)
        if done >= total:
            self._bar.close()


def simulation_progress(quiet: bool) -> Callable[[str, int, int], None] | None:
    """A `progress(stage, done, total)` for `pipeline.run`: one `SimulationProgress` per stage."""
    if quiet:
        return None
    stages: dict[str, SimulationProgress] = {}

    def report(stage: str, done: int, total: int) -> None:
        if stage not in stages:
            stages[stage] = SimulationProgress(stage)
        stages[stage](done, total)

    return report


def at_bounds(problem: DesignProblem, design: Design) -> list[str]:
    """For each flat design entry, the bound it ended at: "lower", "upper" or "" (neither).

    An entry is at a bound within `AT_BOUND_TOLERANCE`; an entry whose two bounds are equal is
    "fixed".

    Example:
        >>> problem = assay.DesignProblem(
        ...     jnp.array([0.0, 0.5, 1.0]), exogenous={"a": dist.Normal(0.0, 1.0)},
        ...     simulate=lambda theta, phi: theta * phi["a"], cost=lambda trace: trace.sum(),
        ...     lower=jnp.zeros(3), upper=jnp.ones(3),
        ... )
        >>> at_bounds(problem, jnp.array([1e-9, 0.5, 1.0]))
        ['lower', '', 'upper']
    """
    flat = np.asarray(problem.flatten(design), dtype=np.float64)
    lower, upper = problem.flat_bounds()
    width = upper - lower  # inf where a side is open

    def tolerance(bound: np.ndarray) -> np.ndarray:
        scale = np.where(np.isfinite(width), width, np.maximum(1.0, np.abs(bound)))
        return AT_BOUND_TOLERANCE * scale

    at_lower = np.isfinite(lower) & (flat - lower <= tolerance(lower))
    at_upper = np.isfinite(upper) & (upper - flat <= tolerance(upper))
    return [
        "fixed" if low == high else "lower" if is_low else "upper" if is_high else ""
        for low, high, is_low, is_high in zip(lower, upper, at_lower, at_upper, strict=True)
    ]


DESIGN_HEADER = ("entry", "initial", "optimized", "lower", "upper", "at bound")
"""The columns of `design_rows`."""


def design_rows(
    problem: DesignProblem, initial: Design, optimized: Design
) -> list[tuple[str, float, float, float, float, str]]:
    """One row per design entry, by its name (`problem.entry_names`): the initial and optimized
    values, the bounds (+-inf where open) and the bound the optimized value ended at
    (`at_bounds`); the columns are `DESIGN_HEADER`.

    Example:
        >>> design_rows(toy_problem, jnp.array([1.0]), jnp.array([2.0]))
        [('theta[0]', 1.0, 2.0, -inf, inf, '')]
    """
    lower, upper = problem.flat_bounds()
    before = np.asarray(problem.flatten(initial), dtype=np.float64)
    after = np.asarray(problem.flatten(optimized), dtype=np.float64)
    return [
        (name, float(a), float(b), float(low), float(high), flag)
        for name, a, b, low, high, flag in zip(
            problem.entry_names,
            before,
            after,
            lower,
            upper,
            at_bounds(problem, optimized),
            strict=True,
        )
    ]


def bound_note(problem: DesignProblem, design: Design, listed: int = 10) -> str | None:
    """A sentence naming the entries that ended at a bound (`at_bounds`), `None` if none did.

    Example:
        >>> problem = assay.DesignProblem(
        ...     jnp.array([1.0, 1.0]), exogenous={"a": dist.Normal(0.0, 1.0)},
        ...     simulate=lambda theta, phi: theta * phi["a"], cost=lambda trace: trace.sum(),
        ...     lower=jnp.zeros(2), upper=jnp.array([5.0, jnp.inf]),
        ... )
        >>> bound_note(problem, jnp.array([5.0, 0.0]))
        'at a bound: theta[0] (upper), theta[1] (lower); the optimum may lie beyond, so widen a bound unless it is a limit of the system'
    """  # noqa: E501
    flags = at_bounds(problem, design)
    ended = [
        f"{name} ({flag})"
        for name, flag in zip(problem.entry_names, flags, strict=True)
        if flag in ("lower", "upper")
    ]
    if not ended:
        return None
    more = f" and {len(ended) - listed} more" if len(ended) > listed else ""
    return (
        f"at a bound: {', '.join(ended[:listed])}{more}; the optimum may lie beyond, so widen "
        "a bound unless it is a limit of the system"
    )
