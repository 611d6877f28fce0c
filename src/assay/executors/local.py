"""`LocalExecutor`: every task in this process, one after another (what `executor=None` does)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax

from assay.executors.base import OnResult, TaskFunction

__all__ = ["LocalExecutor"]


class LocalExecutor:
    """Run every task in this process, one after another (what `executor=None` does).

    Its one worker is this process, and a task may use all of its JAX devices: block maxima
    shard a task's blocks over them (see `docs/design.md`: set
    `XLA_FLAGS=--xla_force_host_platform_device_count=<cores>` before JAX starts). Items are
    passed as they are, never pickled.

    Example:
        >>> executor = LocalExecutor()
        >>> executor.map(lambda context, x: x * x, [1, 2, 3])
        [1, 4, 9]
    """

    def __init__(self) -> None:
        self._context: dict[str, Any] = {}

    def __repr__(self) -> str:
        return "LocalExecutor()"

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    @property
    def workers(self) -> int:
        """1: this process."""
        return 1

    @property
    def devices(self) -> int:
        """This process's JAX devices."""
        return len(jax.devices())

    def describe(self) -> str:
        """`"local"`."""
        return "local"

    def map(
        self, task: TaskFunction, items: Sequence[Any], on_result: OnResult | None = None
    ) -> list[Any]:
        """`[task(context, item) for item in items]`, in order."""
        results = []
        for index, item in enumerate(items):
            results.append(task(self._context, item))
            if on_result is not None:
                on_result(index, results[-1])
        return results
