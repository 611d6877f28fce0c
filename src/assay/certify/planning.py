"""Planning block maxima: what a block's samples are (`BlockJob`), how its blocks are computed
(`Layout`), and how a run of blocks is cut into chunks and tasks.

Block `b` (an absolute index) draws its samples from `jax.random.fold_in(key, b)`, so a block's
numbers depend on nothing this plan decides: chunk sizes, devices, executors and tasks change
where and how fast blocks are computed, never their bits.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from assay._precision import Precision
from assay._types import Design, Exogenous
from assay.problem import DesignProblem

__all__ = [
    "TASKS_PER_WORKER",
    "TOP_VALUES",
    "BlockJob",
    "Layout",
    "in_precision",
    "plan",
    "resolve_vary",
    "round_blocks",
    "task_blocks",
    "task_indices",
]

TOP_VALUES = 16
"""Largest samples kept per block (`BlockMaxima.top`): `min(TOP_VALUES, block_size)` of them."""
TASKS_PER_WORKER = 4
"""Block tasks per worker that a run on several workers aims for: smaller tasks balance the load
and lose less when a worker dies, larger ones cost less overhead per task."""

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


# --- what a block is ---------------------------------------------------------------------------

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
                design, phis = in_precision((design, draws(block_keys)), precision)
                metrics = problem.evaluate(design, phis, metric, chunk_size=inner)
                return jnp.reshape(metrics, (group, block_size))

            return metric_values
        names = self.vary or ()

        def slope_values(design: Design, block_keys: jax.Array) -> jax.Array:
            design, phis = in_precision((design, draws(block_keys)), precision)
            metrics = problem.evaluate(design, phis, metric, chunk_size=inner)
            metrics = jnp.reshape(metrics, (group, 2, block_size))
            flat = jnp.concatenate(
                [jnp.reshape(phis[name], (group, 2, block_size, -1)) for name in names], axis=-1
            )
            distance = jnp.linalg.norm(flat[:, 0] - flat[:, 1], axis=-1)
            return jnp.abs(metrics[:, 0] - metrics[:, 1]) / distance

        return slope_values


def in_precision(tree: Any, precision: Precision) -> Any:
    """`tree` with its floating-point leaves cast to float32 for `"single"`, else unchanged.

    Example:
        >>> in_precision({"x": jnp.ones(2), "n": jnp.arange(2)}, "single")["x"].dtype
        dtype('float32')
    """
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


def plan(
    problem: DesignProblem,
    design: Design,
    block_size: int,
    blocks: int,
    draws_per_sample: int,
    chunk_blocks: int | None,
    devices: int,
) -> tuple[int, Layout]:
    """Blocks per chunk (a multiple of `devices` times the group) and the layout.

    A chunk's traces and draws stay near 256 MiB, unless `chunk_blocks` is given; blocks of
    at least 256 samples are computed in groups of about 2,048 simulations.

    Example:
        >>> plan(toy_problem, jnp.array([1.0]), 1000, 40, 1, None, 2)
        (32, Layout(inner=None, group=2))
    """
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
    return round_blocks(chunk_blocks, devices * layout.group), layout


def round_blocks(count: int, multiple: int) -> int:
    return -(-count // multiple) * multiple


def task_blocks(planned: int, remaining: int, workers: int, group: int) -> int:
    """Blocks per task: `planned` (what fits in memory) for one worker; for several, small
    enough to give each worker `TASKS_PER_WORKER` tasks of the `remaining` blocks. Whole groups.

    Example:
        >>> task_blocks(26, 40, 1, 1), task_blocks(26, 40, 2, 1), task_blocks(26, 40, 2, 4)
        (26, 5, 8)
    """
    if workers > 1:
        planned = max(1, min(planned, -(-remaining // (workers * TASKS_PER_WORKER))))
    return round_blocks(planned, group)


def task_indices(start: int, done: int, blocks: int, size: int) -> list[np.ndarray]:
    """The absolute block indices of each task: blocks `start + done` to `start + blocks - 1`
    in tasks of `size`, the last one padded by repeating its first block (whose repeated
    results are dropped).

    Example:
        >>> [t.tolist() for t in task_indices(10, 1, 6, 2)]
        [[11, 12], [13, 14], [15, 15]]
    """
    tasks = []
    for offset in range(done, blocks, size):
        count = min(size, blocks - offset)
        indices = np.arange(start + offset, start + offset + size, dtype=np.uint32)
        indices[count:] = start + offset
        tasks.append(indices)
    return tasks


def resolve_vary(
    problem: DesignProblem, vary: Sequence[str] | None, nominal: Mapping[str, Any] | None
) -> tuple[tuple[str, ...], dict[str, Any]]:
    """The varied names (sorted) and the values at which the other varying names are frozen,
    checked: a sensitivity study's job (`vary=None`: every name the problem does not freeze).

    Example:
        >>> resolve_vary(toy_problem, ["a"], {"b": 0.5})
        (('a',), {'b': 0.5})
    """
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
