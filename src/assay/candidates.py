"""Choosing the optimized design among several optima by their certificates.

An optimization with several starts (`assay.optimize(starts=K)`) ends at up to K optima, and
returns the best by the objective on its sample set. Two optima of nearly the same objective can
have very different certified bounds (issue #20: the AGV's corrected variant has two, of mean
cost 2.689 and 2.705, bounded at 0.146 m and 0.291 m), and a tail term fitted to a few runs of
the sample set can rank them wrongly (docs/risk.md). `assay run --starts K --candidates M`
therefore:

1. takes the M best *distinct* optima by objective (`distinct_optima`);
2. certifies each with a screening certificate of `SCREEN_BLOCKS` blocks (`screen_candidates`),
   on draws of their own (`assay._keys.screening_key`), not the run's certificate draws;
3. keeps the lowest screened bound (`lowest_bound`) and makes that start's optimum the run's
   optimized design (`winning_result`), which the run then certifies in full on the
   certificate draws, which did not choose it.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from jax.flatten_util import ravel_pytree

from assay._types import Key
from assay.certify.certificate import Certificate, certify
from assay.optimize.result import OptimizeResult, start_as_run
from assay.problem import DesignProblem

logger = logging.getLogger(__name__)

SCREEN_BLOCKS = 200
"""Blocks of a screening certificate (fewer when the run's own certificate has fewer)."""

DISTINCT_TOLERANCE = 1e-3
"""Two optima are the same when every entry differs by at most this fraction of its scale: the
width of its box where both bounds are finite, else max(1, |a_i|, |b_i|). Starts that reach one
local minimum of a smooth objective stop within the method's tolerance of it, much closer than
this (1e-6 apart in tests/test_candidates.py's two wells); optima this close have nearly the
same certificate, so screening both would spend blocks on one optimum."""


def distinct_optima(
    designs: Sequence[np.ndarray],
    objectives: Sequence[float],
    count: int,
    lower: np.ndarray,
    upper: np.ndarray,
    tolerance: float = DISTINCT_TOLERANCE,
) -> list[int]:
    """The indices of the `count` best distinct designs by objective, best first.

    The designs are taken in order of objective (ties by index); one is kept unless it is the
    same optimum as one kept before it (`DISTINCT_TOLERANCE` says when), until `count` are
    kept. Fewer are returned when fewer are distinct.

    Args:
        designs: flat designs (float64), one per start.
        objectives: the objective at each design, on the optimization's sample set.
        count: how many to keep, >= 1.
        lower, upper: the flat bounds (`-inf` / `inf` where unbounded).
        tolerance: the fraction of each entry's scale within which two designs are the same.

    Example:
        >>> designs = [np.array([0.9]), np.array([-1.0]), np.array([1.0]), np.array([1.0000001])]
        >>> distinct_optima(designs, [0.5, 0.2, 0.1, 0.1], 3, np.array([-2.0]), np.array([2.0]))
        [2, 1, 0]
    """
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 1:
        raise ValueError(f"count must be an integer >= 1, got {count!r}")
    if len(designs) != len(objectives):
        raise ValueError(
            f"give one objective per design: got {len(designs)} designs and "
            f"{len(objectives)} objectives"
        )
    if not tolerance >= 0.0:
        raise ValueError(f"tolerance must be a number >= 0, got {tolerance!r}")
    flats = [np.asarray(design, dtype=np.float64).ravel() for design in designs]
    width = np.asarray(upper, dtype=np.float64) - np.asarray(lower, dtype=np.float64)
    if any(flat.shape != width.shape for flat in flats):
        raise ValueError(
            f"every design must have the bounds' {width.size} entries, got designs of sizes "
            f"{sorted({flat.size for flat in flats})}"
        )

    def same(a: np.ndarray, b: np.ndarray) -> bool:
        scale = np.where(np.isfinite(width), width, np.maximum(1.0, np.maximum(abs(a), abs(b))))
        return bool(np.all(np.abs(a - b) <= tolerance * scale))

    kept: list[int] = []
    for index in sorted(range(len(flats)), key=lambda i: (objectives[i], i)):
        if not any(same(flats[index], flats[other]) for other in kept):
            kept.append(index)
        if len(kept) == count:
            break
    return kept


def lowest_bound(bounds: Sequence[float | None]) -> int:
    """The index of the lowest bound: the winner among screened candidates.

    A bound that is None or NaN (no bound was found) ranks as infinite; ties go to the earlier
    index, which in `distinct_optima`'s order is the better objective.

    Example:
        >>> lowest_bound([0.29, 0.15, None, 0.15])
        1
    """
    if not bounds:
        raise ValueError("no bounds to choose from")

    def rank(index: int) -> tuple[float, int]:
        bound = bounds[index]
        return (np.inf if bound is None or np.isnan(bound) else float(bound), index)

    return min(range(len(bounds)), key=rank)


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One screened optimum.

    Attributes:
        start: the start it came from (0: the given design's).
        result: that start's `OptimizeResult` (its design and figures on the sample set).
        certificate: its screening certificate.
    """

    start: int
    result: OptimizeResult
    certificate: Certificate

    @property
    def bound(self) -> float | None:
        """The screening certificate's stated bound."""
        return self.certificate.bound

    def to_dict(self, winner: bool) -> dict[str, Any]:
        """The candidate as summary.json lists it: start, flat design, objective, mean,
        variance, terms, status, the screen's size, its bound and statement, and `winner`."""
        result, certificate = self.result, self.certificate
        return {
            "start": self.start,
            "design": np.asarray(ravel_pytree(result.design)[0], dtype=np.float64).tolist(),
            "objective": result.objective,
            "mean": result.mean,
            "variance": result.variance,
            "terms": result.terms,
            "status": result.status,
            "blocks": certificate.blocks,
            "block_size": certificate.block_size,
            "bound": certificate.bound,
            "statement": certificate.statement,
            "winner": winner,
        }


def screen_candidates(
    problem: DesignProblem,
    result: OptimizeResult,
    count: int,
    *,
    key: Key,
    folder: str | Path,
    blocks: int = SCREEN_BLOCKS,
    holdout: int = 0,
    tolerance: float = DISTINCT_TOLERANCE,
    progress: Callable[[str, int, int], None] | None = None,
    **options: Any,
) -> list[Candidate]:
    """Certify the `count` best distinct optima of a multi-start optimization, each with a small
    certificate, best objective first.

    The candidates are `distinct_optima` of `result.starts`, whatever each start's status (a
    start that stopped without converging still ended at an evaluated design, which its
    certificate judges). Every candidate is certified with the same key, so on the same draws
    (common random numbers). Its block maxima are stored in `folder/maxima-candidate-K.npz` and
    its certificate saved as `folder/certificate-candidate-K.json`, K its start, so that calling
    again with the same arguments resumes without simulating the finished blocks.

    Args:
        problem: the problem `result` optimized.
        result: `assay.optimize(..., starts=K)`'s result, K >= 2 (not interrupted).
        count: how many candidates, >= 1; fewer are screened when fewer optima are distinct.
        key: the screening certificates' key (a run's `assay._keys.screening_key`).
        folder: where the stores and certificates go.
        blocks: fitted blocks of each screening certificate.
        holdout: its held-out blocks (0: none; a screen ranks, the winner's full certificate
            tests soundness).
        tolerance: `distinct_optima`'s.
        progress: `progress(stage, done, total)`, stage `"screen start K"`.
        **options: the other options of `assay.certify` (metric, block_size, method, content,
            confidence, precision, fit_key, executor, problem_spec).

    Example:
        >>> def cost(t):  # two wells, x = 1 lower in mean, its noise larger
        ...     return (t["x"] ** 2 - 1) ** 2 - 0.1 * t["x"] + 0.1 * (1.5 + t["x"]) * t["a"]
        >>> problem = assay.DesignProblem(
        ...     jnp.array([0.9]), exogenous={"a": dist.Normal(0.0, 1.0)},
        ...     simulate=lambda theta, phi: {"x": theta[0], "a": phi["a"]}, cost=cost,
        ...     lower=jnp.array([-2.0]), upper=jnp.array([2.0]),
        ... )
        >>> result = assay.optimize(problem, key=jax.random.key(0), samples=64, starts=4)
        >>> candidates = screen_candidates(
        ...     problem, result, 2, key=jax.random.key(1), folder=tmp_path, blocks=20,
        ...     block_size=20,
        ... )
        >>> [round(float(c.result.design[0]), 1) for c in candidates]  # best objective first
        [1.0, -1.0]
        >>> candidates[lowest_bound([c.bound for c in candidates])].start == candidates[1].start
        True
    """
    if not result.starts:
        raise ValueError(
            "result has a single start; optimize with starts=K (K >= 2) to choose among optima"
        )
    flats = [np.asarray(ravel_pytree(start.design)[0], dtype=np.float64) for start in result.starts]
    lower, upper = problem.flat_bounds()
    chosen = distinct_optima(
        flats, [start.objective for start in result.starts], count, lower, upper, tolerance
    )
    if len(chosen) < count:
        logger.info("%d distinct optima among %d starts; screening those", len(chosen), len(flats))
    folder = Path(folder)
    candidates = []
    for k in chosen:
        logger.info("screening the optimum of start %d with %d blocks", k, blocks)
        certificate = certify(
            problem,
            result.starts[k].design,
            key=key,
            blocks=blocks,
            holdout=holdout,
            store=folder / f"maxima-candidate-{k}.npz",
            progress=stage_progress(progress, f"screen start {k}"),
            **options,
        )
        certificate.save(folder / f"certificate-candidate-{k}.json")
        candidates.append(Candidate(k, result.starts[k], certificate))
    return candidates


def stage_progress(
    progress: Callable[[str, int, int], None] | None, stage: str
) -> Callable[[int, int], None] | None:
    """The `progress(done, total)` of one certificate that reports to a run's
    `progress(stage, done, total)` as `stage` (None without one).

    Example:
        >>> seen = []
        >>> stage_progress(lambda *report: seen.append(report), "screen start 2")(5, 10)
        >>> seen, stage_progress(None, "certify initial")
        ([('screen start 2', 5, 10)], None)
    """
    if progress is None:
        return None
    return lambda done, total: progress(stage, done, total)


def winning_result(
    result: OptimizeResult, start: int, *, held_out: dict[str, dict[str, float]] | None
) -> OptimizeResult:
    """`result` with start `start`'s optimum as its optimized design.

    The design and what describes it (objective, mean, variance, terms, status, message,
    iterations, evaluations, history) are the start's; the given design's initial figures, the
    settings, the timings and every start's result (`starts`) stay `result`'s.

    Args:
        result: `assay.optimize(..., starts=K)`'s result.
        start: the winning start.
        held_out: the held-out figures of the initial and the winning design (`result.held_out`
            where the winner is `result`'s own optimum or the risk has no tail).

    Example:
        >>> problem = assay.DesignProblem(
        ...     jnp.array([0.9]), exogenous={"a": dist.Normal(0.0, 1.0)},
        ...     simulate=lambda theta, phi: theta[0] + 0.1 * phi["a"],
        ...     cost=lambda x: (x**2 - 1) ** 2 - 0.1 * x,
        ...     lower=jnp.array([-2.0]), upper=jnp.array([2.0]),
        ... )
        >>> result = assay.optimize(problem, key=jax.random.key(0), samples=16, starts=3)
        >>> other = max(range(3), key=lambda k: result.starts[k].objective)
        >>> chosen = winning_result(result, other, held_out=None)
        >>> chosen.objective == result.starts[other].objective, len(chosen.starts)
        (True, 3)
    """
    if not result.starts:
        raise ValueError("result has a single start; there is no start to choose")
    if isinstance(start, bool) or not isinstance(start, int | np.integer):
        raise ValueError(f"start must be an integer, got {start!r}")
    if not 0 <= start < len(result.starts):
        raise ValueError(f"start must be in 0..{len(result.starts) - 1}, got {start}")
    chosen = result.starts[start]
    return start_as_run(
        result.starts,
        start,
        message=(
            f"start {start} of {len(result.starts)} has the lowest screened bound: {chosen.message}"
        ),
        compile_time=result.compile_time,
        run_time=result.run_time,
        settings=result.settings,
        held_out=held_out,
    )
