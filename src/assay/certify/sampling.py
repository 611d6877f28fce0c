"""Block maxima of a metric (Algorithm 1) and of slopes (Algorithm 2), chunked, sharded, resumable.

Block `b` (an absolute index) draws its samples from `jax.random.fold_in(key, b)`, so the maxima
do not depend on how blocks are grouped into chunks, on the number of devices, or on whether a run
was interrupted and resumed from a store.

Besides its maximum, each block keeps its `TOP_VALUES` largest samples (all of them for a smaller
block), for peaks-over-threshold fits and exact counts of runs above a threshold
(`BlockMaxima.exceedances`).

A simulation whose metric is NaN or ±inf is a *failed simulation*. Failures are counted per block
and never dropped: a block containing one has maximum `+inf` (and `+inf` among its top values).
With `nonfinite="error"` (the default) sampling finishes and then raises a `ValueError` that says
how many failed, in which blocks, and what the first failed runs drew (their block is simulated
once more to find them: only the counts are kept while sampling).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import tempfile
import time
import weakref
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import AxisType, NamedSharding, PartitionSpec
from jaxtyping import Float, Int

from assay._precision import Precision, check_precision
from assay._types import Design, Exogenous, Key
from assay.fingerprint import design_hash, fingerprint_differences, problem_fingerprint
from assay.problem import DesignProblem, check_key, format_draw

if TYPE_CHECKING:
    from assay.executors import Executor

__all__ = [
    "TOP_VALUES",
    "BlockJob",
    "BlockMaxima",
    "ProblemSpec",
    "block_maxima",
    "design_hash",
    "slope_maxima",
]

logger = logging.getLogger(__name__)


Progress = Callable[[int, int], Any]
"""`progress(done_simulations, total_simulations)`, called once before the first chunk (with the
simulations read from a store, or 0) and after each chunk."""

_TRACE_BUDGET_BYTES = 256 * 2**20
"""Memory allowed for the traces (and draws) of one chunk of simulations."""
_MAX_CHUNK_SAMPLES = 2**15
"""At most this many samples per chunk, whatever the trace size (random-number intermediates)."""
_OVERHEAD_BYTES_PER_SAMPLE = 256
"""A rough allowance for intermediates per sample beyond the trace and the draws."""
_GROUP_SAMPLES = 2048
"""Blocks are computed in groups of about this many simulations (one vmap): a group of two AGV
blocks of 1,000 ran 1.24x faster than one block at a time, to the same bits."""
_MAX_GROUP = 4
_MIN_GROUPED_BLOCK = 256
"""Blocks of fewer simulations run one at a time (group 1), so that small jobs keep the chunk
sizes they ask for (chunks are whole groups)."""
TOP_VALUES = 16
"""Largest samples kept per block (`BlockMaxima.top`): `min(TOP_VALUES, block_size)` of them."""
_STORE_FILE = "block_maxima.npz"
_MAX_BLOCK_INDEX = 2**31 - 1


@dataclasses.dataclass(frozen=True, eq=False)
class BlockMaxima:
    """Maxima of consecutive blocks of simulations of one design.

    Attributes:
        kind: `"worst-case"` (maxima of the metric) or `"sensitivity"` (maxima of slopes).
        metric: the metric's name.
        maxima: one maximum per block, in block order; `inf` for a block with a failure.
        top: each block's `k = min(TOP_VALUES, block_size)` largest samples in descending
            order, a failed sample counting as `inf` (so `top[:, 0] == maxima`).
        failures: the number of failed samples (non-finite metric or slope) in each block.
        start: the absolute index of the first block.
        block_size: samples per block.
        simulations: simulations behind `maxima` (twice the samples for slopes).
        vary: the varied exogenous names (sensitivity only), else `None`.
        design_hash: sha256 of the design's flat float64 bytes.
        key_data: `jax.random.key_data(key)` as a tuple of ints.
        chunk_blocks: blocks per jitted call.
        devices: devices the block axis was sharded over.
        resumed_blocks: blocks read from the store instead of simulated.
        executor: where the blocks ran (`Executor.describe()`, e.g. `"local"`).
        precision: `"double"` or `"single"`, as the blocks were simulated.
        timings: seconds: `"sampling"` (this call) and `"first_chunk"` (includes compilation).
        problem_fingerprint: `assay.fingerprint.problem_fingerprint` of the problem simulated
            (for slopes, with the names that do not vary frozen), `{"digest", "parts"}`.
    """

    kind: Literal["worst-case", "sensitivity"]
    metric: str
    maxima: Float[np.ndarray, " blocks"]
    top: Float[np.ndarray, "blocks k"]
    failures: Int[np.ndarray, " blocks"]
    start: int
    block_size: int
    simulations: int
    vary: tuple[str, ...] | None
    design_hash: str
    key_data: tuple[int, ...]
    chunk_blocks: int
    devices: int
    resumed_blocks: int = 0
    executor: str = "local"
    precision: Precision = "double"
    timings: Mapping[str, float] = dataclasses.field(default_factory=dict)
    problem_fingerprint: Mapping[str, Any] | None = None

    @property
    def blocks(self) -> int:
        """The number of blocks."""
        return int(self.maxima.shape[0])

    @property
    def block_indices(self) -> Int[np.ndarray, " blocks"]:
        """The absolute index of each block (the `fold_in` data of its key)."""
        return np.arange(self.start, self.start + self.blocks)

    @property
    def total_failures(self) -> int:
        """Failed samples over all blocks."""
        return int(self.failures.sum())

    @property
    def failed_blocks(self) -> list[int]:
        """Absolute indices of the blocks with at least one failed sample."""
        return [int(b) for b in self.block_indices[self.failures > 0]]

    def exceedances(self, threshold: float) -> tuple[int, bool]:
        """The samples of all blocks strictly above `threshold`, and whether that count is exact.

        Counted from the kept top values, a failed sample counting as `inf` (above any finite
        threshold). The count is exact unless some block has all its `k` kept values above the
        threshold while it holds more samples than that (`block_size > k`): the count is then
        a lower bound.

        Args:
            threshold: a number, not NaN.

        Returns:
            `(count, exact)`.

        Example:
            >>> result = block_maxima(
            ...     toy_problem, jnp.array([1.0]), key=jax.random.key(0), blocks=8, block_size=100
            ... )
            >>> count, exact = result.exceedances(2.0)
            >>> exact, count == int((result.top > 2.0).sum())
            (True, True)
            >>> result.exceedances(-10.0)  # every kept value: at least 8 x 16
            (128, False)
        """
        value = np.asarray(threshold)
        if value.ndim or value.dtype.kind not in "iuf" or np.isnan(value):
            raise ValueError(f"threshold must be a real number (not NaN), got {threshold!r}")
        above = self.top > float(value)
        count = int(above.sum())
        k = self.top.shape[1]
        exact = self.block_size <= k or not bool(above[:, -1].any())
        return count, exact


# --- argument checks ----------------------------------------------------------------------------


def _check_count(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or int(value) != value or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _key_data(key: jax.Array) -> tuple[int, ...]:
    return tuple(int(x) for x in np.asarray(jax.random.key_data(key)).ravel())


def _check_nonfinite(nonfinite: str) -> None:
    if nonfinite not in ("error", "inf"):
        raise ValueError(f"nonfinite must be 'error' or 'inf', got {nonfinite!r}")


# --- the jitted chunk ---------------------------------------------------------------------------

BlockValues = Callable[[Design, jax.Array], jax.Array]
"""`values(design, block_keys) -> (group, block_size)`: the samples of a group of blocks."""


@dataclasses.dataclass(frozen=True)
class Layout:
    """How the blocks of a job are computed (picklable; it travels with the job's tasks).

    Attributes:
        inner: the in-block chunk size (`None`: one vmap over the block's samples).
        group: blocks computed together in one vmap. It depends only on the problem's trace
            size and the block size, never on chunking, devices or executor, so a block is
            computed by the same code wherever it runs.
    """

    inner: int | None
    group: int = 1


@dataclasses.dataclass(frozen=True)
class BlockJob:
    """What defines a block's samples, apart from the problem, design and key (picklable).

    An executor's worker rebuilds the block function from this and a problem it loaded from
    its spec, so the samples are computed by the same code wherever they run.

    Attributes:
        kind: `"worst-case"` (the metric) or `"sensitivity"` (slopes).
        metric: the metric's name.
        block_size: samples per block (pairs for slopes).
        vary: the varied names (sensitivity only).
        frozen: values at which `prepare` freezes the names that do not vary (sensitivity only).
        precision: `"double"` (as given) or `"single"`: the design and the draws are cast to
            float32 before simulating (see `block_maxima`).
    """

    kind: Literal["worst-case", "sensitivity"]
    metric: str
    block_size: int
    vary: tuple[str, ...] | None = None
    frozen: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    precision: Precision = "double"

    @property
    def draws_per_sample(self) -> int:
        """Simulations per sample: 1, or 2 for a slope's pair."""
        return 2 if self.kind == "sensitivity" else 1

    @property
    def top_values(self) -> int:
        """Largest samples kept per block: `min(TOP_VALUES, block_size)`."""
        return min(TOP_VALUES, self.block_size)

    def prepare(self, problem: DesignProblem) -> DesignProblem:
        """The problem the blocks simulate: `problem` with `frozen` frozen."""
        return problem.freeze(**self.frozen) if self.frozen else problem

    def values(self, problem: DesignProblem, layout: Layout) -> BlockValues:
        """The samples of a group of `layout.group` blocks of the prepared `problem`."""
        block_size, metric, precision = self.block_size, self.metric, self.precision
        inner, group = layout.inner, layout.group
        per_block = block_size * self.draws_per_sample

        def draws(block_keys: jax.Array) -> Exogenous:
            # Each block's draws come from its own key, as when blocks run one at a time.
            phis = jax.vmap(lambda k: problem.sample_exogenous(k, per_block))(block_keys)
            return jax.tree_util.tree_map(
                lambda x: jnp.reshape(x, (group * per_block, *x.shape[2:])), phis
            )

        if self.kind == "worst-case":

            def metric_values(design: Design, block_keys: jax.Array) -> jax.Array:
                design, phis = _in_precision((design, draws(block_keys)), precision)
                metrics = problem.evaluate(design, phis, metric, chunk_size=inner)
                return jnp.reshape(metrics, (group, block_size))

            return metric_values
        names = self.vary or ()

        def slope_values(design: Design, block_keys: jax.Array) -> jax.Array:
            design, phis = _in_precision((design, draws(block_keys)), precision)
            metrics = problem.evaluate(design, phis, metric, chunk_size=inner)
            metrics = jnp.reshape(metrics, (group, 2, block_size))
            flat = jnp.concatenate(
                [jnp.reshape(phis[name], (group, 2, block_size, -1)) for name in names], axis=-1
            )
            distance = jnp.linalg.norm(flat[:, 0] - flat[:, 1], axis=-1)
            return jnp.abs(metrics[:, 0] - metrics[:, 1]) / distance

        return slope_values


def _in_precision(tree: Any, precision: Precision) -> Any:
    """`tree` with its floating-point leaves cast to float32 for `"single"`, else unchanged."""
    if precision == "double":
        return tree

    def cast(leaf: Any) -> Any:
        leaf = jnp.asarray(leaf)
        return leaf.astype(jnp.float32) if jnp.issubdtype(leaf.dtype, jnp.floating) else leaf

    return jax.tree_util.tree_map(cast, tree)


def _nbytes(tree: Any) -> int:
    return sum(
        math.prod(leaf.shape) * np.dtype(leaf.dtype).itemsize
        for leaf in jax.tree_util.tree_leaves(tree)
    )


def _bytes_per_sample(problem: DesignProblem, design: Design, draws_per_sample: int) -> int:
    """Trace plus draws of one sample, from shapes only (nothing is simulated)."""
    phis = jax.eval_shape(lambda k: problem.sample_exogenous(k, 1), jax.random.key(0))
    phi = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), phis)
    trace = jax.eval_shape(problem.simulate, design, phi)
    return draws_per_sample * (_nbytes(trace) + _nbytes(phi)) + _OVERHEAD_BYTES_PER_SAMPLE


def _plan(
    problem: DesignProblem,
    design: Design,
    block_size: int,
    blocks: int,
    draws_per_sample: int,
    chunk_blocks: int | None,
    devices: int,
) -> tuple[int, Layout]:
    """Blocks per chunk (a multiple of `devices` times the group) and the layout."""
    per_sample = _bytes_per_sample(problem, design, draws_per_sample)
    samples_fitting = max(1, min(_TRACE_BUDGET_BYTES // per_sample, _MAX_CHUNK_SAMPLES))
    per_block = block_size * draws_per_sample
    if per_block > samples_fitting:
        layout = Layout(inner=samples_fitting, group=1)
    elif per_block < _MIN_GROUPED_BLOCK:
        layout = Layout(inner=None, group=1)
    else:
        fitting = samples_fitting // per_block
        group = max(1, min(_MAX_GROUP, _GROUP_SAMPLES // per_block, fitting))
        layout = Layout(inner=None, group=group)
    if chunk_blocks is None:
        chunk_blocks = max(1, min(blocks, samples_fitting // per_block))
    return _round_blocks(chunk_blocks, devices * layout.group), layout


def _round_blocks(count: int, multiple: int) -> int:
    return -(-count // multiple) * multiple


ChunkFunction = Callable[[Design, jax.Array, np.ndarray], tuple[jax.Array, jax.Array, jax.Array]]
"""`chunk(design, key, indices) -> (maxima, failures, top)` of the blocks `indices`."""


def _chunk_function(
    values: BlockValues, chunk_blocks: int, devices: int, group: int, top: int
) -> ChunkFunction:
    """One jitted call computing (maxima, failures, top values) of `chunk_blocks` blocks given
    their indices (`chunk_blocks / devices` a multiple of `group`; `top` values per block)."""
    if chunk_blocks % (devices * group):
        raise ValueError(
            f"a chunk of {chunk_blocks} blocks does not split into groups of {group} blocks on "
            f"{devices} device(s)"
        )

    def one_group(design: Design, key: jax.Array, indices: jax.Array) -> tuple[Any, Any, Any]:
        block_keys = jax.vmap(lambda index: jax.random.fold_in(key, index))(indices)
        samples = values(design, block_keys)
        failed = ~jnp.isfinite(samples)
        counted = jnp.where(failed, jnp.inf, samples)
        maxima = jnp.max(counted, axis=1)
        largest, _ = jax.lax.top_k(counted, top)
        return maxima, jnp.sum(failed, axis=1, dtype=jnp.int32), largest

    def chunk(
        design: Design, key: jax.Array, indices: jax.Array
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        # A loop over groups of a fixed number of blocks: each block is then computed by the
        # same compiled body whatever the chunk's length, so its bits do not depend on how
        # blocks are grouped into chunks, devices or a remote executor's tasks (a vmap over
        # all of a chunk's blocks made the bits depend on the chunk's length).
        groups = jnp.reshape(indices, (-1, group))
        maxima, failures, largest = jax.lax.map(lambda g: one_group(design, key, g), groups)
        return (
            jnp.reshape(maxima, (-1,)),
            jnp.reshape(failures, (-1,)),
            jnp.reshape(largest, (-1, top)),
        )

    if devices == 1:
        jitted = jax.jit(chunk)
        return lambda design, key, indices: jitted(design, key, jnp.asarray(indices))
    mesh = jax.make_mesh((devices,), ("blocks",), axis_types=(AxisType.Auto,))
    sharded = NamedSharding(mesh, PartitionSpec("blocks"))
    # Each device loops over its own blocks (shard_map: a scan cannot be split across devices
    # by the partitioner). `check_vma=False` is needed for a scan inside shard_map (jax 0.10).
    per_device = jax.shard_map(
        chunk,
        mesh=mesh,
        in_specs=(PartitionSpec(), PartitionSpec(), PartitionSpec("blocks")),
        out_specs=(PartitionSpec("blocks"), PartitionSpec("blocks"), PartitionSpec("blocks")),
        check_vma=False,
    )
    jitted = jax.jit(per_device)
    return lambda design, key, indices: jitted(design, key, jax.device_put(indices, sharded))


_LOCAL_CHUNKS: weakref.WeakKeyDictionary[DesignProblem, dict[str, Any]] = (
    weakref.WeakKeyDictionary()
)


def local_chunk_function(
    problem: DesignProblem, job: BlockJob, layout: Layout, chunk_blocks: int, devices: int
) -> ChunkFunction:
    """The chunk function for this process, compiled once per problem (while it lives) and job.

    Certifying a second design of the same problem, as `assay run` does for the initial and
    the optimized design, then compiles nothing (3-4 s saved per certificate on the AGV case).
    """
    compiled = _LOCAL_CHUNKS.setdefault(problem, {})
    name = repr((job, layout, chunk_blocks, devices, job.top_values))
    if name not in compiled:
        compiled[name] = _chunk_function(
            job.values(problem, layout), chunk_blocks, devices, layout.group, job.top_values
        )
    return compiled[name]


OnBlocks = Callable[[int, Any, Any, Any], Any]
"""`on_result(task, maxima, failures, top)`, called as each block task finishes."""


def _run_tasks(
    run_chunk: ChunkFunction,
    design: Design,
    key: jax.Array,
    tasks: Sequence[np.ndarray],
    on_result: OnBlocks,
) -> None:
    """Run tasks (equal-length arrays of block indices) in this process, one jitted call each."""
    for task, indices in enumerate(tasks):
        chunk_maxima, chunk_failures, chunk_top = run_chunk(design, key, indices)
        on_result(task, np.asarray(chunk_maxima), np.asarray(chunk_failures), np.asarray(chunk_top))


# --- problem specs ------------------------------------------------------------------------------

ProblemSpec = tuple[str, Mapping[str, Any]]
"""`(spec, options)` as `assay.cases.load_problem(spec, **options)` takes them: how a remote
executor's workers load the problem (a problem object holds closures and is never shipped)."""


def _check_problem_spec(problem_spec: Any) -> ProblemSpec | None:
    """`None`, `"spec"` or `("spec", {options})`, normalized; a file spec's path made absolute."""
    if problem_spec is None:
        return None
    if isinstance(problem_spec, str):
        problem_spec = (problem_spec, {})
    if (
        not isinstance(problem_spec, tuple | list)
        or len(problem_spec) != 2
        or not isinstance(problem_spec[0], str)
        or not isinstance(problem_spec[1], Mapping)
    ):
        raise ValueError(
            "problem_spec must be a spec string or (spec, options), e.g. ('agv', {}) or "
            f"('path/to/file.py:factory', {{'option': 1}}), got {problem_spec!r}"
        )
    spec, options = problem_spec
    path, separator, name = spec.rpartition(":")
    if separator and path.endswith(".py"):
        spec = f"{Path(path).resolve()}:{name}"
    return spec, dict(options)


# --- the store ----------------------------------------------------------------------------------


def _store_file(store: str | os.PathLike[str]) -> Path:
    path = Path(store)
    if path.suffix == ".npz":
        return path
    if path.exists() and not path.is_dir():
        raise ValueError(f"store must be a .npz file or a directory, got the file {str(path)!r}")
    return path / _STORE_FILE


def _read_store(
    path: Path, identity: Mapping[str, Any], top_values: int
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray] | None:
    """`(start, maxima, failures, top)` of a store of this run, `None` if there is none."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            stored = json.loads(str(data["identity"]))
            start = int(data["start"])
            maxima = np.asarray(data["maxima"], dtype=np.float64)
            failures = np.asarray(data["failures"], dtype=np.int64)
            top = np.asarray(data["top"], dtype=np.float64) if "top" in data.files else None
    except (OSError, KeyError, ValueError) as error:
        raise ValueError(
            f"store {str(path)!r} is not a block-maxima store written by assay ({error}); "
            "remove it or give another path"
        ) from None
    different = sorted(k for k in set(stored) | set(identity) if stored.get(k) != identity.get(k))
    if different:
        details = "; ".join(_store_difference(k, stored.get(k), identity.get(k)) for k in different)
        raise ValueError(
            f"store {str(path)!r} belongs to a different run ({details}); "
            "give a new store path for this problem, design, key, metric and block size, or "
            "delete it (its blocks are then simulated again)"
        )
    if top is None or top.shape != (maxima.shape[0], top_values):
        found = "no top values" if top is None else f"top values of shape {top.shape}"
        raise ValueError(
            f"store {str(path)!r} was written by another version of assay: it holds {found}, "
            f"and this version keeps the {top_values} largest samples of each of its "
            f"{maxima.shape[0]} blocks; delete it (its blocks are then simulated again) or "
            "pass another store="
        )
    return start, maxima, failures, top


def _store_difference(name: str, stored: Any, requested: Any) -> str:
    """One entry of a store's identity that differs from the run's, in words."""
    if name != "problem":
        return f"{name}: stored {stored!r}, requested {requested!r}"
    if not isinstance(stored, Mapping):
        return "it was written without a problem fingerprint, by an older assay"
    differences = fingerprint_differences(stored, requested, "the store", "this problem")
    return f"another problem: {'; '.join(differences)}"


def _write_store(
    path: Path,
    identity: Mapping[str, Any],
    start: int,
    maxima: np.ndarray,
    failures: np.ndarray,
    top: np.ndarray,
) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as file:
            np.savez(
                file,
                identity=np.asarray(json.dumps(identity, sort_keys=True)),
                start=np.asarray(start),
                maxima=maxima,
                failures=failures,
                top=top,
            )
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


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
    chunk_blocks: int | None,
    nonfinite: str,
    store: str | os.PathLike[str] | None,
    progress: Progress | None,
    executor: Executor | None,
    problem_spec: ProblemSpec | str | None,
) -> BlockMaxima:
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
    if executor is not None and not callable(getattr(executor, "run_blocks", None)):
        raise ValueError(
            f"executor must be None or an assay executor (LocalExecutor, RayExecutor), "
            f"got {executor!r}"
        )
    problem_spec = _check_problem_spec(problem_spec)
    problem.metric(metric)
    key = check_key(key)
    digest = design_hash(problem, design)
    fingerprint = problem_fingerprint(problem)
    key_data = _key_data(key)
    devices = len(jax.devices()) if executor is None else executor.devices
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
    store_path = _store_file(store) if store is not None else None
    store_start, store_maxima, store_failures, store_top = start, maxima[:0], failures[:0], top[:0]
    if store_path is not None:
        stored = _read_store(store_path, identity, top_values)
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
    planned, layout = _plan(
        problem, design, block_size, blocks, draws_per_sample, chunk_blocks, devices
    )
    if done < blocks and executor is not None and chunk_blocks is None:
        planned = _round_blocks(executor.task_blocks(planned, blocks - done), layout.group)
    if done < blocks:
        # Tasks of `planned` whole blocks each; the last one padded by repeating a real block,
        # whose result is discarded. Results may arrive in any order (a remote executor); the
        # store keeps the finished prefix, so a stopped run resumes at its first missing block.
        offsets = list(range(done, blocks, planned))
        tasks = []
        for offset in offsets:
            count = min(planned, blocks - offset)
            indices = np.arange(start + offset, start + offset + planned, dtype=np.uint32)
            indices[count:] = start + offset
            tasks.append(indices)
        finished = np.zeros(blocks, dtype=bool)
        finished[:done] = True
        state = {"prefix": done, "finished": done}

        def on_result(task: int, chunk_maxima: Any, chunk_failures: Any, chunk_top: Any) -> None:
            nonlocal first_chunk
            offset = offsets[task]
            count = min(planned, blocks - offset)
            maxima[offset : offset + count] = np.asarray(chunk_maxima, dtype=np.float64)[:count]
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
                _write_store(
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
        if executor is None:
            run_chunk = local_chunk_function(problem, job, layout, len(tasks[0]), devices)
            _run_tasks(run_chunk, design, key, tasks, on_result)
        else:
            executor.run_blocks(problem, problem_spec, job, layout, design, key, tasks, on_result)
        if state["prefix"] != blocks:
            missing = [start + b for b in np.flatnonzero(~finished)[:10]]
            raise RuntimeError(f"the executor returned without computing blocks {missing}")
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
        executor="local" if executor is None else executor.describe(),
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
    chunk_blocks: int | None = None,
    nonfinite: Literal["error", "inf"] = "error",
    store: str | os.PathLike[str] | None = None,
    progress: Progress | None = None,
    executor: Executor | None = None,
    problem_spec: ProblemSpec | str | None = None,
    precision: Precision = "double",
) -> BlockMaxima:
    """Maxima of `metric` over blocks of independent simulations (the paper's Algorithm 1).

    Block `b` (`start <= b < start + blocks`) simulates `block_size` draws of
    `problem.sample_exogenous(jax.random.fold_in(key, b), block_size)` and keeps the largest
    metric, and its `min(TOP_VALUES, block_size)` largest metrics in `top`. Chunks of
    `chunk_blocks` blocks run in one jitted call compiled once (the last chunk is padded); with
    several JAX devices the chunk's block axis is sharded across them. The maxima and top values
    are identical whatever `chunk_blocks`, the device count, or an interrupted and resumed store.

    Args:
        problem: the design problem.
        design: the design to simulate (a pytree like `problem.design`).
        key: a JAX key; block `b` uses `fold_in(key, b)`.
        metric: `"cost"` or a name in `problem.metrics`.
        blocks: the number of blocks.
        block_size: simulations per block.
        start: the absolute index of the first block.
        chunk_blocks: blocks per jitted call; `None` picks one so that a chunk's traces and
            draws stay near 256 MiB (larger blocks are evaluated in pieces).
        nonfinite: what a NaN/inf metric (a failed simulation) does: `"error"` raises a
            `ValueError` after sampling, quoting the exogenous draws of the first failed runs;
            `"inf"` counts it as `+inf` (the block maximum is inf).
        store: a `.npz` path or a directory (which then holds `block_maxima.npz`). Maxima and
            top values are saved atomically after every chunk; a later call with the same store
            resumes at the first missing block. A store of another problem (its fingerprint,
            `assay.fingerprint`), design, key, metric, block size or precision is an error, and
            so is one written by an older assay without the top values or the fingerprint
            (delete it or pass another store).
        progress: `progress(done_simulations, total_simulations)`, called before the first chunk
            and after each chunk.
        executor: where the chunks run: `None` (this process, the block axis sharded over its
            JAX devices), an `assay.executors.LocalExecutor` (the same) or a `RayExecutor`
            (chunks as tasks on a Ray cluster's workers; identical maxima on the same platform).
        problem_spec: `(spec, options)` naming `problem` for `assay.cases.load_problem`
            (a case name or `"path/file.py:factory"`); needed by a `RayExecutor`, whose
            workers load the problem themselves. It must load the same problem.
        precision: `"double"` simulates the design and draws as they are; `"single"` casts
            every floating-point leaf of both to float32 first, for a simulator that computes
            in the precision of its inputs. On the AGV case that made 1,000 x 1,000 block maxima
            1.3x faster, with maxima within 2.4e-5 relative of the float64 ones. The draws are
            made as in double precision, so both certify the same random runs.

    Returns:
        The maxima, top values and failures per block, and sizes, keys and timings.

    Example:
        >>> import jax, jax.numpy as jnp, numpyro.distributions as dist
        >>> problem = DesignProblem(
        ...     jnp.array([1.0]),
        ...     exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Uniform(0.0, 1.0)},
        ...     simulate=lambda theta, phi: theta[0] * phi["a"] + phi["b"],
        ...     cost=lambda trace: trace,
        ... )
        >>> result = block_maxima(
        ...     toy_problem, jnp.array([1.0]), key=jax.random.key(0), blocks=8, block_size=100
        ... )
        >>> result.maxima.shape, result.top.shape, result.simulations
        ((8,), (8, 16), 800)
    """

    return _run(
        problem,
        design,
        job=BlockJob("worst-case", metric, int(block_size), precision=precision),
        key=key,
        identity_extra={"frozen": _frozen_identity(problem.frozen)},
        blocks=blocks,
        block_size=block_size,
        start=start,
        chunk_blocks=chunk_blocks,
        nonfinite=nonfinite,
        store=store,
        progress=progress,
        executor=executor,
        problem_spec=problem_spec,
    )


# --- Algorithm 2 --------------------------------------------------------------------------------


def _frozen_identity(values: Mapping[str, Any]) -> dict[str, Any]:
    return {name: np.asarray(values[name], dtype=np.float64).tolist() for name in sorted(values)}


def _resolve_vary(
    problem: DesignProblem, vary: Sequence[str] | None, nominal: Mapping[str, Any] | None
) -> tuple[tuple[str, ...], dict[str, Any]]:
    """The varied names and the values at which the others are frozen."""
    if isinstance(vary, str):
        vary = [vary]
    varying = problem.varying
    if vary is None:
        names = tuple(varying)
    else:
        names = tuple(sorted(set(vary)))
        unknown = sorted(set(names) - set(problem.exogenous))
        if unknown:
            raise ValueError(
                f"vary names {unknown} are not exogenous names of this problem; "
                f"its names are {sorted(problem.exogenous)}"
            )
        already = sorted(set(names) & set(problem.frozen))
        if already:
            raise ValueError(
                f"vary names {already} are frozen in this problem and cannot vary; "
                f"the varying names are {varying}"
            )
    if not names:
        raise ValueError(
            f"nothing to vary: the problem's varying names are {varying}, vary was {vary!r}"
        )
    nominal = dict(nominal or {})
    unknown = sorted(set(nominal) - set(problem.exogenous))
    if unknown:
        raise ValueError(
            f"nominal names {unknown} are not exogenous names; "
            f"known are {sorted(problem.exogenous)}"
        )
    clash = sorted(set(nominal) & set(names))
    if clash:
        raise ValueError(f"nominal gives values for {clash}, which are varied; drop them from one")
    missing = sorted(set(varying) - set(names) - set(nominal))
    if missing:
        raise ValueError(
            f"nominal values are needed for the names that are not varied: missing {missing}; "
            f"pass nominal={{{', '.join(f'{n!r}: ...' for n in missing)}}} or add them to vary"
        )
    return names, {name: nominal[name] for name in varying if name not in names}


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
    chunk_blocks: int | None = None,
    nonfinite: Literal["error", "inf"] = "error",
    store: str | os.PathLike[str] | None = None,
    progress: Progress | None = None,
    executor: Executor | None = None,
    problem_spec: ProblemSpec | str | None = None,
    precision: Precision = "double",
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
    names, frozen = _resolve_vary(problem, vary, nominal)
    job = BlockJob(
        "sensitivity", metric, int(block_size), vary=names, frozen=frozen, precision=precision
    )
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
        chunk_blocks=chunk_blocks,
        nonfinite=nonfinite,
        store=store,
        progress=progress,
        executor=executor,
        problem_spec=problem_spec,
    )
