"""`BlockMaxima`: the maxima of consecutive blocks of simulations, with what made them.

Besides its maximum, each block keeps its `TOP_VALUES` largest samples (all of them for a smaller
block), for peaks-over-threshold fits and exact counts of runs above a threshold
(`BlockMaxima.exceedances`). A failed simulation (a NaN or infinite metric) counts as `+inf`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
from jaxtyping import Float, Int

from assay._precision import Precision

__all__ = ["BlockMaxima"]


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
            >>> from assay.certify.sampling import block_maxima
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
