"""Progress of long work for people: a bar on a terminal, plain lines in a log, nothing when quiet.

Library functions report progress through callbacks (`progress(done, total)` for sampling,
`callback(record)` for optimization) or `logging`; this module turns those into what a person
sees, and is used by the command line only.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

logger = logging.getLogger("assay.progress")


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
