"""`FailureModes`: the failing draws a failure-mode search found, and their distinct modes.

The modes are clusters of the failing draws in the search's standardized unconstrained
coordinates (each coordinate of `assay.failure.unconstrained` centred and scaled by the prior
draws of the search's first batch). `leader_clusters` is greedy and deterministic: the most
likely draw not yet in a cluster leads a new one, which takes every unclustered draw within
`radius` of it; repeat until every draw is in a cluster. The leader is the mode's
representative, the most likely failure of its cluster.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from jaxtyping import Float, Int

from assay._io import atomic_write_json, atomic_write_npz
from assay.certify.records import Record

__all__ = ["FAILING_DRAWS", "FailureMode", "FailureModes", "leader_clusters", "split_rhat"]

FAILING_DRAWS = ("values", "log_prior", "labels")
"""The per-draw arrays that `FailureModes.save` writes to failing_draws.npz beside each
exogenous name (as `exogenous.NAME`), and leaves out of failure_modes.json."""


@dataclass(frozen=True)
class FailureMode(Record):
    """One distinct failure mode: a cluster of failing draws.

    Attributes:
        representative: the cluster's most likely draw (its leader), every exogenous name in
            the problem's own coordinates, without a batch axis.
        index: the representative's row in `FailureModes.exogenous`.
        value: the representative's metric value.
        log_prior: the representative's log prior density.
        size: the cluster's failing draws.
        mass: the sum of the cluster's prior densities over that sum for all failing draws: the
            modes' masses add up to 1. It weighs a mode by how likely its draws are, not by how
            many the chains visited.

    Example:
        >>> mode = FailureMode({"a": np.array(2.0)}, 0, 2.1, -2.9, 3, 1.0)
        >>> mode.to_dict()["representative"]
        {'a': 2.0}
    """

    representative: dict[str, Float[np.ndarray, "..."]]
    index: int
    value: float
    log_prior: float
    size: int
    mass: float


@dataclass(frozen=True)
class FailureModes(Record):
    """The failures a failure-mode search found (`assay.falsify`).

    Attributes:
        method: `"mala"`, `"hmc"`, `"rmh"` or `"random"`.
        metric: the metric's name.
        threshold: a failure is a run whose metric is above it.
        failures: the distinct failing draws found (rows of `exogenous`).
        exogenous: the failing draws, each name an array with a leading axis of `failures`
            rows, in the problem's own coordinates (frozen names at their values).
        values: each failing draw's metric value, above `threshold`.
        log_prior: each failing draw's log prior density (the sum over the varying names of
            their log densities, in the problem's own coordinates).
        labels: each failing draw's mode, an index into `modes`.
        modes: the distinct failure modes, by decreasing `mass`.
        simulations: the metric evaluations made, each gradient evaluation counted as one.
        chains: the Markov chains run (the draws per block for `"random"`).
        steps: the steps of each chain (the blocks of draws for `"random"`).
        acceptance: each chain's mean acceptance probability over the quench (empty for
            `"random"`).
        moved: each chain's fraction of quench steps that moved it (empty for `"random"`).
        split_rhat: each chain's split R-hat of its log target density over the quench, first
            half against second (near 1 for a chain that has settled; empty for `"random"`).
        step_size: the chains' step size in the quench, after adaptation (NaN for
            `"random"`).
        scale: the softplus width s of the tilted target (NaN for `"random"`).
        tau: the tilt's strength in the quench (NaN for `"random"`).
        radius: the clustering radius, in standardized unconstrained coordinates.

    Example:
        >>> result = assay.falsify(toy_problem, toy_problem.design, key=jax.random.key(0),
        ...                        metric="cost", threshold=2.5, chains=4, steps=40, pilot=64)
        >>> bool(np.all(result.values > 2.5)), len(result.values) == result.failures
        (True, True)
    """

    method: str
    metric: str
    threshold: float
    failures: int
    exogenous: dict[str, Float[np.ndarray, "..."]]
    values: Float[np.ndarray, " failures"]
    log_prior: Float[np.ndarray, " failures"]
    labels: Int[np.ndarray, " failures"]
    modes: tuple[FailureMode, ...]
    simulations: int
    chains: int
    steps: int
    acceptance: Float[np.ndarray, " chains"]
    moved: Float[np.ndarray, " chains"]
    split_rhat: Float[np.ndarray, " chains"]
    step_size: float
    scale: float
    tau: float
    radius: float

    def save(self, folder: str | Path) -> None:
        """Write the search into `folder` (made if missing), each file atomically:
        `failing_draws.npz` (each exogenous name as `exogenous.NAME`, and the `FAILING_DRAWS`)
        and `failure_modes.json` (everything else, the modes' representative draws included).
        """
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        arrays = {f"exogenous.{name}": value for name, value in self.exogenous.items()}
        arrays.update({name: getattr(self, name) for name in FAILING_DRAWS})
        atomic_write_npz(folder / "failing_draws.npz", **arrays)
        record = self.to_dict()
        summary = {k: v for k, v in record.items() if k not in ("exogenous", *FAILING_DRAWS)}
        atomic_write_json(folder / "failure_modes.json", summary)


def leader_clusters(
    points: Float[np.ndarray, "n d"], log_prior: Float[np.ndarray, " n"], radius: float
) -> tuple[Int[np.ndarray, " n"], Int[np.ndarray, " k"]]:
    """Greedy leader clustering: each cluster is a ball of `radius` around its most likely draw.

    Leaders are taken in decreasing `log_prior` (ties by position), each taking every draw not
    yet clustered within `radius` (Euclidean) of it.

    Returns:
        Each point's cluster and each cluster's leader (an index into `points`), clusters in
        the order their leaders were taken.

    Example:
        >>> points = np.array([[0.0], [0.5], [5.0], [5.2]])
        >>> labels, leaders = leader_clusters(points, np.array([-1.0, -0.5, -3.0, -2.0]), 1.0)
        >>> labels.tolist(), leaders.tolist()
        ([0, 0, 1, 1], [1, 3])
    """
    order = np.argsort(-log_prior, kind="stable")
    labels = np.full(len(points), -1, np.int64)
    leaders: list[int] = []
    for candidate in order:
        if labels[candidate] >= 0:
            continue
        free = labels < 0
        near = free & (np.linalg.norm(points - points[candidate], axis=1) <= radius)
        labels[near] = len(leaders)
        leaders.append(int(candidate))
    return labels, np.asarray(leaders, np.int64)


def split_rhat(series: Float[np.ndarray, "chains n"]) -> Float[np.ndarray, " chains"]:
    """Each chain's split R-hat: the first half of its series against the second half.

    The potential scale reduction sqrt(((n - 1) / n W + B / n) / W) of two halves of n states
    (Gelman et al.), W the mean within-half variance and B n times the variance of the half
    means. Near 1 when both halves sample the same distribution; above about 1.1 when the
    chain is still drifting. NaN for a chain whose halves are constant, or shorter than 4.

    Example:
        >>> drifting = np.arange(8.0)[None]
        >>> settled = np.array([[0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0]])
        >>> np.round(split_rhat(np.concatenate([drifting, settled])), 3).tolist()
        [2.356, 0.866]
    """
    half = series.shape[1] // 2
    if half < 2:
        return np.full(series.shape[0], np.nan)
    first, second = series[:, :half], series[:, half : 2 * half]
    within = 0.5 * (np.var(first, axis=1, ddof=1) + np.var(second, axis=1, ddof=1))
    means = np.stack([first.mean(axis=1), second.mean(axis=1)])
    between = half * np.var(means, axis=0, ddof=1)
    pooled = (half - 1) / half * within + between / half
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(within > 0, np.sqrt(pooled / within), np.nan)
