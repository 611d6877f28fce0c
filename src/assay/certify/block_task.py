"""The block task: what computes a task of whole blocks, in this process or on a worker.

`compute_blocks(context, task)` is the module-level task that block maxima give an executor's
`map` (`assay.executors`); a `BlockTask` is its item, and everything in it is picklable, so the
same code computes a block wherever it runs. Its problem is a `assay.shipping.ProblemSource`:
the caller's problem itself in the caller's process, else its spec or a cloudpickled copy,
checked against the caller's fingerprint on the worker.

A task's blocks run as one compiled call (`chunk_function`): the blocks' groups in a loop
(`lax.map`) inside it, the chunk's block axis sharded over the task's devices.
"""

from __future__ import annotations

import dataclasses
import weakref
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import AxisType, NamedSharding, PartitionSpec

from assay._types import Design
from assay.certify.planning import BlockJob, BlockValues, Layout
from assay.problem import DesignProblem
from assay.shipping import ProblemSource

__all__ = ["BlockTask", "ChunkFunction", "chunk_function", "compiled_chunk", "compute_blocks"]


ChunkFunction = Callable[[Design, jax.Array, np.ndarray], tuple[jax.Array, jax.Array, jax.Array]]
"""`chunk(design, key, indices) -> (maxima, failures, top)` of the blocks `indices`."""


def chunk_function(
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


_CHUNKS: weakref.WeakKeyDictionary[DesignProblem, dict[str, Any]] = weakref.WeakKeyDictionary()


def compiled_chunk(
    problem: DesignProblem, job: BlockJob, layout: Layout, chunk_blocks: int, devices: int
) -> ChunkFunction:
    """The chunk function of `problem` and `job` in this process, made once per problem (while
    it lives: a worker keeps its problems in its context) and job.

    Certifying a second design of the same problem, as `assay run` does for the initial and
    the optimized design, then compiles nothing.
    """
    compiled = _CHUNKS.setdefault(problem, {})
    name = repr((job, layout, chunk_blocks, devices, job.top_values))
    if name not in compiled:
        compiled[name] = chunk_function(
            job.values(problem, layout), chunk_blocks, devices, layout.group, job.top_values
        )
    return compiled[name]


@dataclasses.dataclass(frozen=True, eq=False)
class BlockTask:
    """One task of block maxima: the blocks `indices` of `job` for `design` and the key.

    Attributes:
        problem: where the task finds its problem (`assay.shipping.TaskProblem`), as the job
            simulates it.
        job: what a block's samples are.
        layout: how the blocks are computed.
        design: the design, with NumPy leaves.
        key_data: `jax.random.key_data(key)`; block `b` uses `fold_in(key, b)`.
        key_impl: the key's implementation (`str(jax.random.key_impl(key))`).
        indices: the absolute indices of the task's blocks (the last task's padded).
        devices: JAX devices the task's blocks are sharded over where it runs.
    """

    problem: ProblemSource
    job: BlockJob
    layout: Layout
    design: Design
    key_data: np.ndarray
    key_impl: str
    indices: np.ndarray
    devices: int


def compute_blocks(
    context: dict[str, Any], task: BlockTask
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`(maxima, failures, top)` of the task's blocks, one row per index (an executor's task).

    Example:
        >>> from assay.certify.planning import BlockJob, Layout
        >>> from assay.shipping import TaskProblem
        >>> key = jax.random.key(0)
        >>> task = BlockTask(
        ...     TaskProblem(toy_problem), BlockJob("worst-case", "cost", 10), Layout(None),
        ...     np.array([1.0]), np.asarray(jax.random.key_data(key)),
        ...     str(jax.random.key_impl(key)), np.array([0, 1], dtype=np.uint32), 1,
        ... )
        >>> maxima, failures, top = compute_blocks({}, task)
        >>> maxima.shape, failures.tolist(), top.shape
        ((2,), [0, 0], (2, 10))
    """
    problem = task.problem.problem(context)
    chunk = compiled_chunk(problem, task.job, task.layout, len(task.indices), task.devices)
    key_data = jnp.asarray(task.key_data, dtype=jnp.uint32)
    key = jax.random.wrap_key_data(key_data, impl=task.key_impl)
    maxima, failures, top = chunk(task.design, key, task.indices)
    return np.asarray(maxima), np.asarray(failures), np.asarray(top)
