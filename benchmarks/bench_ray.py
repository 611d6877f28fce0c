"""What a Ray executor costs and gives on this machine, beside the in-process baseline.

- AGV block maxima (`max_estimation_error`, 40 blocks x 1,000 simulations) per second: in this
  process (the block axis sharded over its host devices, as `assay certify` runs it) and on a
  local Ray instance with two workers (one core each), compilation excluded from both; their ratio;
- the first Ray run on fresh workers (each compiles the chunk function once);
- Ray's fixed cost per run: starting a local instance with its workers, and shutting it down;
- Ray's cost per task: a task that does nothing, round trip, two workers.

The Ray figures come from `RayExecutor`, the path `--executor ray` takes. A sanity check that the
two executors gave the same maxima is part of the run (an error if not).
"""

from __future__ import annotations

import time

import jax
import numpy as np

from assay.cases import load_problem
from assay.certify.sampling import BlockMaxima, block_maxima
from assay.executors import RayExecutor
from assay.problem import DesignProblem

BLOCKS = 40
BLOCK_SIZE = 1000
TASKS = 200
"""No-op tasks timed for the per-task overhead."""


def _nothing(context: dict, item: int) -> int:
    return item


def _maxima(problem: DesignProblem, executor: RayExecutor | None) -> tuple[float, BlockMaxima]:
    """Seconds of one AGV block-maxima run, and the run."""
    options = {} if executor is None else {"executor": executor, "problem_spec": "agv"}
    started = time.perf_counter()
    result = block_maxima(
        problem,
        problem.design,
        key=jax.random.key(0),
        metric="max_estimation_error",
        blocks=BLOCKS,
        block_size=BLOCK_SIZE,
        **options,
    )
    return time.perf_counter() - started, result


def _padded(run: BlockMaxima) -> int:
    return -(-run.blocks // run.chunk_blocks) * run.chunk_blocks


def rows() -> list[tuple[str, float, str]]:
    devices = len(jax.devices())
    simulations = BLOCKS * BLOCK_SIZE
    problem = load_problem("agv")  # one problem: its jitted chunk is compiled once
    _maxima(problem, None)
    local, local_run = _maxima(problem, None)

    executor = RayExecutor(num_workers=2, num_cpus=2)
    started = time.perf_counter()
    executor.__enter__()
    try:
        start = time.perf_counter() - started
        first, _ = _maxima(problem, executor)
        remote, remote_run = _maxima(problem, executor)
        executor.map(_nothing, range(10))
        began = time.perf_counter()
        executor.map(_nothing, range(TASKS))
        per_task = (time.perf_counter() - began) / TASKS
    finally:
        began = time.perf_counter()
        executor.__exit__(None, None, None)
        shutdown = time.perf_counter() - began
    if not np.array_equal(local_run.maxima, remote_run.maxima):
        raise AssertionError("the Ray executor's maxima differ from the local ones")
    return [
        (
            f"AGV maxima {BLOCKS} x {BLOCK_SIZE}, in process ({devices} devices)",
            simulations / local,
            "sims/s",
        ),
        (f"AGV maxima {BLOCKS} x {BLOCK_SIZE}, Ray, 2 workers", simulations / remote, "sims/s"),
        ("Ray 2 workers / in process", local / remote, "ratio"),
        # Tasks are whole blocks; the last one is padded to the task's length (wasted work).
        ("blocks simulated in process (chunks padded)", _padded(local_run), f"/{BLOCKS}"),
        ("blocks simulated on Ray (tasks padded)", _padded(remote_run), f"/{BLOCKS}"),
        ("Ray first run on fresh workers (compile included)", first, "s"),
        ("Ray local instance start (2 workers ready)", start, "s"),
        ("Ray local instance shutdown", shutdown, "s"),
        ("Ray overhead per task (no-op round trip, 2 workers)", per_task * 1e3, "ms"),
    ]
