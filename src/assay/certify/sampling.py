"""Block maxima of a metric (Algorithm 1) and of slopes (Algorithm 2), chunked, sharded, resumable.

Block `b` (an absolute index) draws its samples from `jax.random.fold_in(key, b)`, so the maxima
do not depend on how blocks are grouped into chunks, on the number of devices, on the executor
that ran them, or on whether a run was interrupted and resumed from a store.

Besides its maximum, each block keeps its `TOP_VALUES` largest samples (all of them for a smaller
block), for peaks-over-threshold fits and exact counts of runs above a threshold
(`BlockMaxima.exceedances`).

A simulation whose metric is NaN or ±inf is a *failed simulation*. Failures are counted per block
and never dropped: a block containing one has maximum `+inf` (and `+inf` among its top values).
With `nonfinite="error"` (the default) sampling finishes and then raises a `ValueError` that says
how many failed, in which blocks, and what the first failed runs drew (their block is simulated
once more to find them: only the counts are kept while sampling).

This module is the entry point and the driver; the parts are planning (`planning`: what a block
is, chunks and tasks), the block task that computes them wherever it runs (`block_task`), the
result (`maxima`) and the store (`storing`).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal, TypedDict, Unpack

import jax
import numpy as np

from assay._keys import key_words
from assay._precision import Precision, check_precision
from assay._types import Design, Key
from assay.certify.block_task import BlockTask, compute_blocks
from assay.certify.maxima import BlockMaxima
from assay.certify.planning import (
    TOP_VALUES,
    BlockJob,
    Layout,
    plan,
    resolve_vary,
    task_blocks,
    task_indices,
)
from assay.certify.storing import read_store, store_file, write_store
from assay.executors import Executor, LocalExecutor
from assay.fingerprint import design_hash, problem_fingerprint
from assay.problem import DesignProblem, check_key, format_draw
from assay.shipping import ProblemSpec, TaskProblem, check_problem_spec

__all__ = [
    "TOP_VALUES",
    "BlockJob",
    "BlockMaxima",
    "Layout",
    "ProblemSpec",
    "SamplingOptions",
    "block_maxima",
    "check_options",
    "design_hash",
    "slope_maxima",
]

logger = logging.getLogger(__name__)

Progress = Callable[[int, int], Any]
"""`progress(done_simulations, total_simulations)`, called once before the first chunk (with the
simulations read from a store, or 0) and after each chunk."""


class SamplingOptions(TypedDict, total=False):
    """How the blocks run, each optional: the keyword arguments `block_maxima`, `slope_maxima`,
    `certify` and `sensitivity` share (`block_maxima` says what each does).

    Example:
        >>> options: SamplingOptions = {"chunk_blocks": 4, "precision": "single"}
        >>> sorted(options)
        ['chunk_blocks', 'precision']
    """

    chunk_blocks: int | None
    nonfinite: Literal["error", "inf"]
    store: str | os.PathLike[str] | None
    progress: Progress | None
    executor: Executor | None
    problem_spec: ProblemSpec | str | None
    precision: Precision


_MAX_BLOCK_INDEX = 2**31 - 1


# --- argument checks ----------------------------------------------------------------------------


def _check_count(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or int(value) != value or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_options(function: str, options: Mapping[str, Any], known: Any) -> None:
    """Refuse a keyword argument that `function` does not take, as Python would, naming the
    public function and the options it does take (`known`, a TypedDict of them).

    Example:
        >>> check_options("block_maxima", {"chunk_blocks": 4}, SamplingOptions)
        >>> check_options("block_maxima", {"chunk": 4}, SamplingOptions)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        TypeError: block_maxima() got an unexpected keyword argument 'chunk'; ...
    """
    names = known.__required_keys__ | known.__optional_keys__
    unknown = sorted(set(options) - names)
    if unknown:
        raise TypeError(
            f"{function}() got an unexpected keyword argument {unknown[0]!r}; the options it "
            f"takes beside key are {sorted(names)}"
        )


def _check_nonfinite(nonfinite: str) -> None:
    if nonfinite not in ("error", "inf"):
        raise ValueError(f"nonfinite must be 'error' or 'inf', got {nonfinite!r}")


# --- the common driver --------------------------------------------------------------------------


def _run(
    problem: DesignProblem,
    design: Design,
    *,
    job: BlockJob,
    key: Any,
    identity_extra: Mapping[str, Any],
    blocks: int,
    block_size: int,
    start: int,
    chunk_blocks: int | None = None,
    nonfinite: str = "error",
    store: str | os.PathLike[str] | None = None,
    progress: Progress | None = None,
    executor: Executor | None = None,
    problem_spec: ProblemSpec | str | None = None,
    precision: Precision = "double",
) -> BlockMaxima:
    """Block maxima of `job` in `precision` for `problem` (as the job simulates it: slopes'
    names frozen)."""
    job = dataclasses.replace(job, precision=precision)
    kind, metric, draws_per_sample = job.kind, job.metric, job.draws_per_sample
    blocks = _check_count("blocks", blocks, 1)
    block_size = _check_count("block_size", block_size, 1)
    start = _check_count("start", start, 0)
    if start + blocks - 1 > _MAX_BLOCK_INDEX:
        raise ValueError(
            f"block indices run to {start + blocks - 1}, above the largest supported "
            f"{_MAX_BLOCK_INDEX}"
        )
    if chunk_blocks is not None:
        chunk_blocks = _check_count("chunk_blocks", chunk_blocks, 1)
    _check_nonfinite(nonfinite)
    check_precision(job.precision, design)
    if progress is not None and not callable(progress):
        raise ValueError(f"progress must be a callable(done, total) or None, got {progress!r}")
    if executor is not None and not isinstance(executor, Executor):
        raise ValueError(
            "executor must be None or an assay executor (LocalExecutor, RayExecutor, "
            f"DaskExecutor), got {executor!r}"
        )
    problem_spec = check_problem_spec(problem_spec)
    problem.metric(metric)
    key = check_key(key)
    digest = design_hash(problem, design)
    fingerprint = problem_fingerprint(problem)
    key_data = key_words(key)
    per_block = block_size * draws_per_sample
    end = start + blocks

    top_values = job.top_values
    maxima = np.full(blocks, np.nan)
    failures = np.zeros(blocks, dtype=np.int64)
    top = np.full((blocks, top_values), np.nan)
    done = 0
    identity = {
        "kind": kind,
        "metric": metric,
        "block_size": block_size,
        "design_hash": digest,
        "key_data": list(key_data),
        "key_impl": str(jax.random.key_impl(key)),
        "problem": fingerprint,
        **identity_extra,
    }
    if job.precision != "double":
        # Only when not the default, so that stores written before the option still resume.
        identity["precision"] = job.precision
    store_path = store_file(store) if store is not None else None
    store_start, store_maxima, store_failures, store_top = start, maxima[:0], failures[:0], top[:0]
    if store_path is not None:
        stored = read_store(store_path, identity, top_values)
        if stored is not None:
            store_start, store_maxima, store_failures, store_top = stored
            store_end = store_start + store_maxima.shape[0]
            if not store_start <= start <= store_end:
                raise ValueError(
                    f"store {str(store_path)!r} holds blocks {store_start}..{store_end - 1}, "
                    f"which a run starting at block {start} cannot continue; use start="
                    f"{store_start} or another store"
                )
            done = min(store_end, end) - start
            offset = start - store_start
            maxima[:done] = store_maxima[offset : offset + done]
            failures[:done] = store_failures[offset : offset + done]
            top[:done] = store_top[offset : offset + done]
            logger.info("resumed %d of %d blocks from %s", done, blocks, store_path)
    resumed = done

    began = time.perf_counter()
    first_chunk = 0.0
    executor = LocalExecutor() if executor is None else executor
    with executor:
        devices, workers = executor.devices, executor.workers
        planned, layout = plan(
            problem, design, block_size, blocks, draws_per_sample, chunk_blocks, devices
        )
        if done < blocks and chunk_blocks is None:
            planned = task_blocks(planned, blocks - done, workers, layout.group)
        if done < blocks:
            # Tasks of `planned` whole blocks each. Results may arrive in any order (a remote
            # executor); the store keeps the finished prefix, so a stopped run resumes at its
            # first missing block.
            tasks = task_indices(start, done, blocks, planned)
            finished = np.zeros(blocks, dtype=bool)
            finished[:done] = True
            state = {"prefix": done, "finished": done}

            def on_result(task: int, result: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
                nonlocal first_chunk
                chunk_maxima, chunk_failures, chunk_top = result
                offset = int(tasks[task][0]) - start
                count = min(planned, blocks - offset)
                maxima[offset : offset + count] = np.asarray(chunk_maxima, np.float64)[:count]
                failures[offset : offset + count] = np.asarray(chunk_failures)[:count]
                top[offset : offset + count] = np.asarray(chunk_top, dtype=np.float64)[:count]
                if not finished[offset]:
                    state["finished"] += count
                finished[offset : offset + count] = True
                if first_chunk == 0.0:
                    first_chunk = time.perf_counter() - began
                prefix = state["prefix"]
                while prefix < blocks and finished[prefix]:
                    prefix += 1
                if store_path is not None and prefix > state["prefix"]:
                    before = start - store_start
                    write_store(
                        store_path,
                        identity,
                        store_start,
                        np.concatenate([store_maxima[:before], maxima[:prefix]]),
                        np.concatenate([store_failures[:before], failures[:prefix]]),
                        np.concatenate([store_top[:before], top[:prefix]]),
                    )
                state["prefix"] = prefix
                logger.debug("blocks %d..%d done", start + offset, start + offset + count - 1)
                if progress is not None:
                    progress(state["finished"] * per_block, blocks * per_block)

            if progress is not None:
                progress(done * per_block, blocks * per_block)
            # In this process a task uses the problem itself; a task sent elsewhere carries
            # the spec, or the problem pickled (`assay.shipping`).
            source = TaskProblem(problem, problem_spec, job.frozen)
            numpy_design = jax.tree_util.tree_map(np.asarray, design)
            key_array = np.asarray(jax.random.key_data(key))
            items = [
                BlockTask(
                    source,
                    job,
                    layout,
                    numpy_design,
                    key_array,
                    identity["key_impl"],
                    indices,
                    max(1, devices // workers),
                )
                for indices in tasks
            ]
            executor.map(compute_blocks, items, on_result)
            if state["prefix"] != blocks:
                missing = [start + b for b in np.flatnonzero(~finished)[:10]]
                raise RuntimeError(f"the executor returned without computing blocks {missing}")
        where = executor.describe()
    elapsed = time.perf_counter() - began

    result = BlockMaxima(
        kind=kind,
        metric=metric,
        maxima=maxima,
        top=top,
        failures=failures,
        start=start,
        block_size=block_size,
        simulations=blocks * per_block,
        vary=job.vary,
        design_hash=digest,
        key_data=key_data,
        chunk_blocks=planned,
        devices=devices,
        resumed_blocks=resumed,
        executor=where,
        precision=job.precision,
        timings={"sampling": elapsed, "first_chunk": first_chunk},
        problem_fingerprint=fingerprint,
    )
    if result.total_failures and nonfinite == "error":
        failed = result.failed_blocks
        shown = ", ".join(str(b) for b in failed[:10]) + (" ..." if len(failed) > 10 else "")
        what = "samples (pairs of simulations)" if kind == "sensitivity" else "simulations"
        raise ValueError(
            f"{result.total_failures} of {blocks * block_size} {what} gave a non-finite "
            f"{metric!r} (NaN or inf) in {len(failed)} blocks: {shown}; "
            f"{_failed_draws(problem, job, layout, design, key, failed[0])}fix the simulator, "
            "or pass nonfinite='inf' to count them as +inf (the bound is then infinite)"
        )
    return result


_SHOWN_FAILURES = 3
"""Failed runs whose draws the non-finite error quotes."""


def _failed_draws(
    problem: DesignProblem,
    job: BlockJob,
    layout: Layout,
    design: Design,
    key: jax.Array,
    block: int,
) -> str:
    """The draws of the first failed runs of `block`, for the non-finite error.

    Only the failure counts are kept while sampling, so this recomputes the one block (its
    draws from `fold_in(key, block)`, as every block's) to find which runs failed.
    """
    block_key = jax.random.fold_in(key, block)
    values = job.values(problem, Layout(inner=layout.inner, group=1))
    samples = np.asarray(jax.jit(values)(design, block_key[None]))[0]
    runs = np.flatnonzero(~np.isfinite(samples))[:_SHOWN_FAILURES].tolist()
    if not runs:
        return ""
    size = job.block_size * job.draws_per_sample
    phis = problem.sample_exogenous(block_key, size)
    names = problem.varying
    if job.kind == "sensitivity":
        shown = "; ".join(
            f"pair {r} drew ({format_draw(phis, r, names)}) and "
            f"({format_draw(phis, job.block_size + r, names)})"
            for r in runs
        )
        where = f"pair r is draws r and {job.block_size} + r"
    else:
        shown = "; ".join(f"run {r} drew {format_draw(phis, r, names)}" for r in runs)
        where = "run r is draw r"
    return (
        f"in block {block}, {shown} ({where} of "
        f"problem.sample_exogenous(jax.random.fold_in(key, {block}), {size})); "
    )


# --- Algorithm 1 --------------------------------------------------------------------------------


def block_maxima(
    problem: DesignProblem,
    design: Design,
    *,
    key: Key,
    metric: str = "cost",
    blocks: int,
    block_size: int,
    start: int = 0,
    **options: Unpack[SamplingOptions],
) -> BlockMaxima:
    """Maxima of `metric` over blocks of independent simulations (the paper's Algorithm 1).

    Block `b` (`start <= b < start + blocks`) simulates `block_size` draws of
    `problem.sample_exogenous(jax.random.fold_in(key, b), block_size)` and keeps the largest
    metric, and its `min(TOP_VALUES, block_size)` largest metrics in `top`. Chunks of
    `chunk_blocks` blocks run in one jitted call compiled once (the last chunk is padded); with
    several JAX devices the chunk's block axis is sharded across them. The maxima and top values
    are identical whatever `chunk_blocks`, the device count, or an interrupted and resumed store.

    The arguments after `start` are `SamplingOptions`, each optional: where no default is said,
    it is `None`.

    Args:
        problem: the design problem.
        design: the design to simulate (a pytree like `problem.design`).
        key: a JAX key; block `b` uses `fold_in(key, b)`.
        metric: `"cost"` (the default) or a name in `problem.metrics`.
        blocks: the number of blocks.
        block_size: simulations per block.
        start: the absolute index of the first block (default 0).
        chunk_blocks: blocks per jitted call; `None` picks one so that a chunk's traces and
            draws stay near 256 MiB (larger blocks are evaluated in pieces).
        nonfinite: what a NaN/inf metric (a failed simulation) does: `"error"` (the default)
            raises a `ValueError` after sampling, quoting the exogenous draws of the first
            failed runs; `"inf"` counts it as `+inf` (the block maximum is inf).
        store: a `.npz` path or a directory (which then holds `block_maxima.npz`). Maxima and
            top values are saved atomically after every chunk; a later call with the same store
            resumes at the first missing block. A store of another problem (its fingerprint,
            `assay.fingerprint`), design, key, metric, block size or precision is an error, and
            so is one written by an older assay without the top values or the fingerprint
            (delete it or pass another store).
        progress: `progress(done_simulations, total_simulations)`, called before the first chunk
            and after each chunk.
        executor: where the chunks run: `None` (this process, the block axis sharded over its
            JAX devices), an `assay.executors.LocalExecutor` (the same), a `RayExecutor` or a
            `DaskExecutor` (chunks as tasks on a cluster's workers; identical maxima on the
            same platform).
        problem_spec: `(spec, options)` naming `problem` for `assay.cases.load_problem`
            (a case name or `"path/file.py:factory"`): a remote executor's workers then load
            the problem themselves, and it must load the same problem. Without it the problem
            is sent to them as it is, by cloudpickle (`assay.shipping`).
        precision: `"double"` (the default) simulates the design and draws as they are;
            `"single"` casts every floating-point leaf of both to float32 first, for a
            simulator that computes in the precision of its inputs (what it gains and how far
            the maxima move: docs/performance.md). The draws are made as in double precision,
            so both certify the same random runs.

    Returns:
        The maxima, top values and failures per block, and sizes, keys and timings.

    Example:
        >>> result = block_maxima(
        ...     toy_problem, jnp.array([1.0]), key=jax.random.key(0), blocks=8, block_size=100
        ... )
        >>> result.maxima.shape, result.top.shape, result.simulations
        ((8,), (8, 16), 800)
    """
    check_options("block_maxima", options, SamplingOptions)
    return _run(
        problem,
        design,
        job=BlockJob("worst-case", metric, int(block_size)),
        key=key,
        identity_extra={"frozen": _frozen_identity(problem.frozen)},
        blocks=blocks,
        block_size=block_size,
        start=start,
        **options,
    )


# --- Algorithm 2 --------------------------------------------------------------------------------


def _frozen_identity(values: Mapping[str, Any]) -> dict[str, Any]:
    return {name: np.asarray(values[name], dtype=np.float64).tolist() for name in sorted(values)}


def slope_maxima(
    problem: DesignProblem,
    design: Design,
    *,
    key: Key,
    metric: str = "cost",
    vary: Sequence[str] | None = None,
    nominal: Mapping[str, Any] | None = None,
    blocks: int,
    block_size: int,
    start: int = 0,
    **options: Unpack[SamplingOptions],
) -> BlockMaxima:
    """Maxima of slopes |J(φ1) - J(φ2)| / ||φ1 - φ2|| over blocks (the paper's Algorithm 2).

    Block `b` draws `2 * block_size` exogenous sets from `fold_in(key, b)`; the first half are the
    φ1 and the second half the φ2 of its `block_size` pairs. The norm is the Euclidean norm over
    the varied names only (each flattened, then concatenated); the other names are frozen at
    `nominal`. A pair whose slope is not finite (a failed simulation, or φ1 = φ2) is a failure.

    Args:
        problem: the design problem.
        design: the design to simulate.
        key: a JAX key; block `b` uses `fold_in(key, b)`.
        metric: the J of the slope, `"cost"` or a name in `problem.metrics`.
        vary: the exogenous names that vary; `None` means every name the problem does not freeze.
        nominal: values for each name that is neither varied nor frozen in `problem`.
        blocks, block_size, start, chunk_blocks, nonfinite, store, progress, executor,
            problem_spec, precision: as in `block_maxima` (`progress` counts simulations: two
            per pair; `problem_spec` names the problem before `nominal` freezes names; with
            `"single"` the slopes' distances are taken between the float32 draws simulated).

    Returns:
        The slope maxima (and in `top` each block's largest slopes) with `kind="sensitivity"`
        and `vary` set.

    Example:
        >>> result = slope_maxima(
        ...     toy_problem, jnp.array([1.0]), key=jax.random.key(0), vary=["a"],
        ...     nominal={"b": 0.5}, blocks=4, block_size=100,
        ... )
        >>> bool((result.maxima <= 1.0 + 1e-6).all())
        True
    """
    check_options("slope_maxima", options, SamplingOptions)
    names, frozen = resolve_vary(problem, vary, nominal)
    job = BlockJob("sensitivity", metric, int(block_size), vary=names, frozen=frozen)
    fixed = job.prepare(problem)
    return _run(
        fixed,
        design,
        job=job,
        key=key,
        identity_extra={"vary": list(names), "frozen": _frozen_identity(fixed.frozen)},
        blocks=blocks,
        block_size=block_size,
        start=start,
        **options,
    )
