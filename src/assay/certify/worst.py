"""The worst runs of a certificate: which simulations made its largest block maxima.

A certificate keeps one maximum per block (`BlockMaxima.maxima`), not the run that made it,
but every block is reproducible: block `b` draws its samples from `fold_in(key, b)`
(`assay.certify.sampling`). `worst_runs` re-simulates only the `count` blocks with the largest
maxima, with the code that sampled them (the same `BlockJob` and `Layout`), finds in each the
run whose metric is the block's maximum, checks that it reproduces the stored maximum to the
bit, and returns the runs' exogenous draws.

For a sensitivity certificate the samples are pairs of runs (block `b` draws `2 * block_size`
sets; pair `i` is sets `i` and `block_size + i`) and the maximum is a slope: the worst pair's
two draws are returned, with the metric of each.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Float, Int

from assay._keys import key_words
from assay._types import Design, Key
from assay.certify.maxima import BlockMaxima
from assay.certify.planning import BlockJob, Layout, in_precision, plan, resolve_vary
from assay.fingerprint import design_hash
from assay.problem import DesignProblem, check_key

__all__ = ["WorstRuns", "worst_runs"]

_FORMAT = "assay-worst-runs-1"


@dataclasses.dataclass(frozen=True, eq=False)
class WorstRuns:
    """The runs behind a certificate's largest block maxima, worst first.

    Attributes:
        kind: `"worst-case"` (runs) or `"sensitivity"` (pairs of runs).
        metric: the metric's name (the J of the slopes for sensitivity).
        vary: the varied exogenous names (sensitivity), else `None`.
        block_size: samples per block (pairs for sensitivity).
        blocks: the absolute index of each worst block (its `fold_in` data), worst first.
        runs: the index of the run (of the pair, for sensitivity) in its block that made the
            block's maximum; the first one where several tie.
        values: the block maxima these runs reproduce (the metric, or the slope), `inf` for a
            failed simulation.
        exogenous: each exogenous name's draws with a leading axis of `len(blocks)`; for
            sensitivity a second axis of 2 holds the pair's two draws. Draws are as made; with
            `precision="single"` the runs simulated their float32 cast.
        pair_values: for sensitivity, the metric of each run of the pair, shape `(count, 2)`;
            `None` for worst-case runs.
        design_hash: sha256 of the design's flat float64 bytes.
        key_data: the certification key's data.
        precision: `"double"` or `"single"`, as the blocks were simulated.

    Example:
        >>> from assay.certify.sampling import block_maxima
        >>> sample = block_maxima(
        ...     toy_problem, jnp.array([1.0]), key=jax.random.key(0), blocks=8, block_size=50
        ... )
        >>> worst = worst_runs(toy_problem, jnp.array([1.0]), jax.random.key(0), sample, count=2)
        >>> bool(worst.values[0] == sample.maxima.max()), worst.exogenous["a"].shape
        (True, (2,))
    """

    kind: Literal["worst-case", "sensitivity"]
    metric: str
    vary: tuple[str, ...] | None
    block_size: int
    blocks: Int[np.ndarray, " count"]
    runs: Int[np.ndarray, " count"]
    values: Float[np.ndarray, " count"]
    exogenous: Mapping[str, np.ndarray]
    pair_values: Float[np.ndarray, "count 2"] | None
    design_hash: str
    key_data: tuple[int, ...]
    precision: str = "double"

    @property
    def count(self) -> int:
        """The number of worst runs (pairs for sensitivity)."""
        return int(self.blocks.shape[0])

    def draws(self, index: int) -> dict[str, np.ndarray]:
        """The exogenous draws of the `index`-th worst run (0: the worst), without the leading
        axis: one run's draws as `problem.simulate` takes them (for sensitivity, each name
        keeps the pair's axis of 2).

        Example:
            >>> from assay.certify.sampling import block_maxima
            >>> sample = block_maxima(
            ...     toy_problem, jnp.array([1.0]), key=jax.random.key(0), blocks=4, block_size=20
            ... )
            >>> worst = worst_runs(toy_problem, jnp.array([1.0]), jax.random.key(0), sample)
            >>> sorted(worst.draws(0)), worst.draws(0)["a"].shape
            (['a', 'b'], ())
        """
        if isinstance(index, bool) or not isinstance(index, int | np.integer):
            raise ValueError(f"index must be an integer, got {index!r}")
        if not -self.count <= index < self.count:
            raise ValueError(f"index must be in [0, {self.count}), got {index}")
        return {name: np.asarray(value[index]) for name, value in self.exogenous.items()}

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (arrays as nested lists); inverse of `from_dict`.

        Example:
            >>> import json
            >>> from assay.certify.sampling import block_maxima
            >>> sample = block_maxima(
            ...     toy_problem, jnp.array([1.0]), key=jax.random.key(0), blocks=4, block_size=20
            ... )
            >>> worst = worst_runs(toy_problem, jnp.array([1.0]), jax.random.key(0), sample)
            >>> back = WorstRuns.from_dict(json.loads(json.dumps(worst.to_dict())))
            >>> back.blocks.tolist() == worst.blocks.tolist()
            True
        """
        return {
            "format": _FORMAT,
            "kind": self.kind,
            "metric": self.metric,
            "vary": None if self.vary is None else list(self.vary),
            "block_size": self.block_size,
            "blocks": self.blocks.tolist(),
            "runs": self.runs.tolist(),
            "values": np.asarray(self.values, dtype=np.float64).tolist(),
            "exogenous": {name: np.asarray(v).tolist() for name, v in self.exogenous.items()},
            "pair_values": None
            if self.pair_values is None
            else np.asarray(self.pair_values, dtype=np.float64).tolist(),
            "design_hash": self.design_hash,
            "key_data": list(self.key_data),
            "precision": self.precision,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> WorstRuns:
        """The worst runs from `to_dict`'s output."""
        if data.get("format") != _FORMAT:
            raise ValueError(
                f"not assay's worst runs: format is {data.get('format')!r}, expected {_FORMAT!r}"
            )
        pair_values = data.get("pair_values")
        return cls(
            kind=data["kind"],
            metric=str(data["metric"]),
            vary=None if data["vary"] is None else tuple(data["vary"]),
            block_size=int(data["block_size"]),
            blocks=np.asarray(data["blocks"], dtype=np.int64),
            runs=np.asarray(data["runs"], dtype=np.int64),
            values=np.asarray(data["values"], dtype=np.float64),
            exogenous={name: np.asarray(v) for name, v in data["exogenous"].items()},
            pair_values=None if pair_values is None else np.asarray(pair_values, np.float64),
            design_hash=str(data["design_hash"]),
            key_data=tuple(int(x) for x in data["key_data"]),
            precision=str(data.get("precision", "double")),
        )


def _group_function(
    problem: DesignProblem, job: BlockJob, layout: Layout
) -> Callable[[Design, jax.Array, jax.Array], tuple[Any, ...]]:
    """A jitted `(design, key, groups) -> (maxima, runs, draws)` over groups of blocks.

    Each group of `layout.group` blocks is computed by the body the sampler's chunk function
    loops over (`job.values` on the blocks' `fold_in` keys, inside a `lax.map`), so the maxima
    have the sampler's bits; besides them it returns the index of each block's largest sample
    and that sample's draws (both draws of a pair for sensitivity).
    """
    values = job.values(problem, layout)
    group, block_size = layout.group, job.block_size
    per_block = block_size * job.draws_per_sample
    pairs = job.kind == "sensitivity"

    def one_group(design: Design, key: jax.Array, indices: jax.Array) -> tuple[Any, ...]:
        block_keys = jax.vmap(lambda index: jax.random.fold_in(key, index))(indices)
        samples = values(design, block_keys)
        counted = jnp.where(jnp.isfinite(samples), samples, jnp.inf)
        maxima = jnp.max(counted, axis=1)
        runs = jnp.argmax(counted, axis=1)
        phis = jax.vmap(lambda k: problem.sample_exogenous(k, per_block))(block_keys)
        rows = jnp.arange(group)
        if pairs:
            picked = {
                name: jnp.stack([leaf[rows, runs], leaf[rows, runs + block_size]], axis=1)
                for name, leaf in phis.items()
            }
        else:
            picked = {name: leaf[rows, runs] for name, leaf in phis.items()}
        return maxima, runs, picked

    def over_groups(design: Design, key: jax.Array, groups: jax.Array) -> tuple[Any, ...]:
        return jax.lax.map(lambda indices: one_group(design, key, indices), groups)

    return jax.jit(over_groups)


def _pair_metrics(
    problem: DesignProblem, design: Design, job: BlockJob, draws: Mapping[str, np.ndarray]
) -> np.ndarray:
    """The metric of each run of the worst pairs (`draws` with axes (count, 2, ...))."""
    count = next(iter(draws.values())).shape[0]
    flat = {
        name: jnp.reshape(jnp.asarray(v), (2 * count, *v.shape[2:])) for name, v in draws.items()
    }
    design, flat = in_precision((design, flat), job.precision)
    metrics = problem.evaluate(design, flat, job.metric)
    return np.asarray(metrics, dtype=np.float64).reshape(count, 2)


def worst_runs(
    problem: DesignProblem,
    design: Design,
    key: Key,
    maxima: BlockMaxima,
    count: int = 5,
    *,
    nominal: Mapping[str, Any] | None = None,
) -> WorstRuns:
    """The runs behind the `count` largest block maxima, re-simulated and checked to the bit.

    Only the worst blocks are simulated again (block `b` from `fold_in(key, b)`, by the code
    the sampler ran), in one jitted call. In each, the run whose metric is the block maximum
    (the first, where several tie) is found and its exogenous draws kept; a failed simulation
    counts as `+inf`, as in the sampler, so a block with a failure yields its failed run.

    Args:
        problem: the problem the maxima were sampled from.
        design: the design they were sampled for.
        key: the key they were sampled with (a run's `certification_key(seed)`, or
            `sensitivity_key(seed)` for its sensitivity certificate).
        maxima: the block maxima (`block_maxima` or `slope_maxima`, held-out blocks included,
            e.g. read back from a certificate's store).
        count: how many worst blocks (fewer when `maxima` has fewer blocks).
        nominal: for sensitivity maxima, the values the names that did not vary were frozen
            at (as given to `slope_maxima`); unused for worst-case maxima.

    Returns:
        The worst runs, worst first.

    Raises:
        ValueError: `design` or `key` is not the one `maxima` was sampled with, or the blocks
            re-simulated do not reproduce the stored maxima (maxima of another problem, say,
            or of another version of assay).

    Example:
        >>> from assay.certify.sampling import block_maxima
        >>> design = jnp.array([1.0])
        >>> sample = block_maxima(
        ...     toy_problem, design, key=jax.random.key(0), blocks=10, block_size=30
        ... )
        >>> worst = worst_runs(toy_problem, design, jax.random.key(0), sample, count=3)
        >>> worst.values.tolist() == sorted(sample.maxima.tolist(), reverse=True)[:3]
        True
        >>> phi = worst.draws(0)
        >>> bool(toy_problem.evaluate(design, {k: v[None] for k, v in phi.items()})[0]
        ...      == worst.values[0])
        True
    """
    if not isinstance(maxima, BlockMaxima):
        raise ValueError(
            f"maxima must be a BlockMaxima (from block_maxima or slope_maxima), got "
            f"{type(maxima).__name__}"
        )
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 1:
        raise ValueError(f"count must be an integer >= 1, got {count!r}")
    key = check_key(key)
    digest = design_hash(problem, design)
    if digest != maxima.design_hash:
        raise ValueError(
            f"the maxima were sampled for another design (design hash {maxima.design_hash[:12]}"
            f"..., this design's {digest[:12]}...); pass the design they certify"
        )
    if key_words(key) != tuple(maxima.key_data):
        raise ValueError(
            f"the maxima were sampled with another key (key data {list(maxima.key_data)}, "
            f"given {list(key_words(key))}); pass the key they were sampled with"
        )
    values = np.asarray(maxima.maxima, dtype=np.float64)
    if np.isnan(values).any():
        raise ValueError(
            "the maxima hold NaN, which no sampled block has: pass a BlockMaxima from "
            "block_maxima or slope_maxima"
        )
    if maxima.kind == "sensitivity":
        names, frozen = resolve_vary(problem, maxima.vary, nominal)
        if names != tuple(maxima.vary or ()):
            raise ValueError(f"the maxima vary {maxima.vary}, which resolved to {names}")
        job = BlockJob(
            "sensitivity",
            maxima.metric,
            maxima.block_size,
            vary=names,
            frozen=frozen,
            precision=maxima.precision,
        )
        problem = job.prepare(problem)
    else:
        if nominal:
            raise ValueError("nominal applies to sensitivity maxima only; these are worst-case")
        job = BlockJob("worst-case", maxima.metric, maxima.block_size, precision=maxima.precision)
    problem.metric(maxima.metric)

    order = np.argsort(-values, kind="stable")[: min(int(count), values.shape[0])]
    blocks = (maxima.start + order).astype(np.int64)
    _, layout = plan(
        problem,
        design,
        job.block_size,
        maxima.blocks,
        job.draws_per_sample,
        chunk_blocks=None,
        devices=1,
    )
    group = layout.group
    padded = np.full(-(-blocks.shape[0] // group) * group, blocks[-1], dtype=np.uint32)
    padded[: blocks.shape[0]] = blocks
    found, runs, picked = _group_function(problem, job, layout)(
        design, key, jnp.asarray(padded.reshape(-1, group))
    )
    n = blocks.shape[0]
    found = np.asarray(found, dtype=np.float64).reshape(-1)[:n]
    runs = np.asarray(runs, dtype=np.int64).reshape(-1)[:n]
    draws = {
        name: np.asarray(leaf).reshape(-1, *np.shape(leaf)[2:])[:n] for name, leaf in picked.items()
    }
    stored = values[order]
    if not np.array_equal(found, stored):
        where = np.flatnonzero(found != stored)
        shown = "; ".join(
            f"block {int(blocks[i])}: stored {stored[i]!r}, re-simulated {found[i]!r}"
            for i in where[:3]
        )
        raise ValueError(
            f"re-simulating the worst blocks did not reproduce the stored maxima ({shown}): "
            "the maxima were not sampled from this problem (a store of another problem or "
            "version of assay?); certify again to get maxima of this one"
        )
    return WorstRuns(
        kind=maxima.kind,
        metric=maxima.metric,
        vary=maxima.vary,
        block_size=maxima.block_size,
        blocks=blocks,
        runs=runs,
        values=found,
        exogenous=draws,
        pair_values=_pair_metrics(problem, design, job, draws)
        if maxima.kind == "sensitivity"
        else None,
        design_hash=digest,
        key_data=tuple(maxima.key_data),
        precision=maxima.precision,
    )
