"""Several starts run together: one thread per start on one batch, the best start as the run.

`start_designs` and `BatchedObjective` (`assay.optimize.starts`) say where the starts begin and
evaluate their designs a round at a time; this runs them, each start's method in a thread of its
own, and makes the best start's result the run's.
"""

from __future__ import annotations

import concurrent.futures
import threading
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

from assay._types import Key
from assay.optimize.evaluator import Evaluator
from assay.optimize.result import OptimizeResult, Status, start_as_run
from assay.optimize.starts import STARTS_FOLD, BatchedObjective


def starts_seed(key: Key) -> np.ndarray:
    """The seed of the starts' Latin hypercube: key data of `fold_in(key, STARTS_FOLD)`.

    Example:
        >>> starts_seed(jax.random.key(0)).dtype
        dtype('uint32')
    """
    return np.asarray(jax.random.key_data(jax.random.fold_in(key, STARTS_FOLD))).ravel()


def start_checkpoint(checkpoint: str | Path | None, start: int) -> Path | None:
    """Start k's checkpoint beside the given one: `run.npz` -> `run.start-k.npz`.

    Example:
        >>> start_checkpoint("runs/toy/run.npz", 2).name, start_checkpoint(None, 2)
        ('run.start-2.npz', None)
    """
    if checkpoint is None:
        return None
    path = Path(checkpoint)
    return path.with_name(f"{path.stem}.start-{start}{path.suffix}")


def best_of_starts(
    starts: list[tuple[int, np.ndarray, Path | None]],
    batch: BatchedObjective,
    make_evaluator: Callable[..., Evaluator],
    run_start: Callable[[int, Evaluator, np.ndarray], OptimizeResult],
    stop: threading.Event,
    interrupt: threading.Event,
) -> OptimizeResult:
    """Run every start in a thread of its own on one batch; the best, holding them all.

    The best is the start with the lowest objective; its result holds every start's in
    `starts`, the given design's initial figures and the batch's compile time. A start that
    fails stops the others at their next iteration, and its error is raised; Ctrl-C stops every
    start (each result `Status.INTERRUPTED`, checkpoints saved).

    Args:
        starts: each start's index, flat initial design and checkpoint (None: none).
        batch: the starts' batched objective.
        make_evaluator: `(k, design, checkpoint, batch) -> Evaluator` of start k.
        run_start: `(k, evaluator, design) -> OptimizeResult`, one start's optimization.
        stop: set when a start fails, so that the others stop at their next iteration.
        interrupt: set on Ctrl-C, so that every start stops.

    Example:
        >>> result = assay.optimize(toy_problem, key=jax.random.key(0), samples=8, starts=2)
        >>> len(result.starts), result.message.startswith("start ")  # made by best_of_starts
        (2, True)
    """

    def one(index: int) -> OptimizeResult:
        k, design, path = starts[index]
        try:
            return run_start(k, make_evaluator(k, design, path, batch), design)
        except BaseException:
            stop.set()
            raise
        finally:
            batch.leave(k)

    with concurrent.futures.ThreadPoolExecutor(len(starts)) as pool:
        futures = [pool.submit(one, index) for index in range(len(starts))]
        try:
            concurrent.futures.wait(futures)
        except KeyboardInterrupt:
            interrupt.set()
            concurrent.futures.wait(futures)
    results = [future.result() for future in futures]  # raises the first start's error
    index = min(range(len(results)), key=lambda k: results[k].objective)
    best = results[index]
    interrupted = any(result.status is Status.INTERRUPTED for result in results)
    return start_as_run(
        tuple(results),
        index,
        status=Status.INTERRUPTED if interrupted else best.status,
        success=best.success and not interrupted,
        message=(
            f"start {index} of {len(results)} is the best: {best.message}"
            + ("; interrupted: run again with the same checkpoint to resume" if interrupted else "")
        ),
        compile_time=batch.compile_time,
        # Every start's clock began with the call (and counts what it replayed).
        run_time=max(result.run_time for result in results),
    )
