"""Objective evaluations for every back-end: compiled once, checked, logged and replayable.

Every evaluation the optimizer asks for is recorded. A checkpoint is that log; resuming replays it
(the back-ends are deterministic, so they ask for the same designs in the same order) and carries
on with fresh evaluations. Replaying costs no simulation and ends at the same bits as a run that
was never interrupted, for every method, without touching a back-end's internal state.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from assay._io import atomic_write_npz
from assay._types import Exogenous
from assay.fingerprint import fingerprint_differences
from assay.problem import format_draw, format_entries

logger = logging.getLogger(__name__)


_SHOWN_SAMPLES = 3
"""Failing samples whose draws the non-finite error quotes."""


class NonFiniteObjectiveError(ValueError):
    """The objective or its gradient was NaN or infinite at some design."""


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """One objective evaluation, in float64 for the back-ends."""

    design: np.ndarray
    objective: float
    mean: float
    variance: float
    gradient: np.ndarray
    seconds: float
    """Wall time of the evaluation (its compilation excluded)."""
    terms: tuple[float, ...] = ()
    """Each term of the risk unweighted, in the order of `Risk.terms`."""


class Evaluator:
    """Evaluates a compiled value-and-gradient function and keeps the log.

    Args:
        function: `(flat_design, phis) -> (objective, gradient, ObjectiveTerms)`
            (`assay.objective.make_value_and_grad`).
        phis_for_step: the sample set for a given step (fixed, or fresh per step).
        dtype: the dtype of the flat design the function expects.
        settings: identifies the run; a checkpoint with other settings is refused.
        checkpoint: where the log is saved (None: nowhere).
        diagnose: `(flat_design, phis) -> per-sample gradients`, used only to explain a
            non-finite gradient.
        entry_names: a name per flat design entry (`DesignProblem.entry_names`), for errors.
        fingerprint: the problem's fingerprint (`assay.fingerprint.problem_fingerprint`),
            saved with the settings: a checkpoint of another problem, or one saved without a
            fingerprint, is then refused, saying what differs. `None` saves and checks none.
        terms: the texts of the risk's terms, in order (a checkpoint written before the
            terms were saved holds only the mean and the variance of the cost).
        compiled: `function` is compiled already (a start's slot of a `BatchedObjective`):
            it is called as it is, and `compile_time` is 0.
    """

    def __init__(
        self,
        function: Callable[..., Any],
        phis_for_step: Callable[[int], Exogenous],
        example_design: np.ndarray,
        settings: dict[str, Any],
        checkpoint: str | Path | None,
        diagnose: Callable[..., Any],
        entry_names: Sequence[str] = (),
        *,
        fingerprint: Mapping[str, Any] | None = None,
        terms: Sequence[str] = ("mean", "variance"),
        compiled: bool = False,
    ) -> None:
        self._phis_for_step = phis_for_step
        self._dtype = example_design.dtype
        self._settings = settings if fingerprint is None else {**settings, "problem": fingerprint}
        self._checkpoint = Path(checkpoint) if checkpoint is not None else None
        self._diagnose = diagnose
        self._entry_names = tuple(entry_names)
        self.terms = tuple(terms)
        self.iteration = 0
        self.log: list[Evaluation] = []
        self.replay: list[Evaluation] = []
        self.replayed_seconds = 0.0
        """What the evaluations replayed from a checkpoint took when they were first made."""
        self.started = time.perf_counter()
        start = time.perf_counter()
        self._compiled = (
            function
            if compiled
            else jax.jit(function).lower(jnp.asarray(example_design), phis_for_step(0)).compile()
        )
        self.compile_time = time.perf_counter() - start if not compiled else 0.0
        if self._checkpoint is not None and self._checkpoint.exists():
            self.replay = _load_log(self._checkpoint, self._settings, self.terms)
            logger.info("resuming from %s: %d evaluations to replay", checkpoint, len(self.replay))

    def __call__(self, flat: np.ndarray, step: int = 0) -> Evaluation:
        flat = np.asarray(flat, dtype=np.float64)
        index = len(self.log)
        if index < len(self.replay):
            logged = self.replay[index]
            if not np.array_equal(logged.design, flat):
                raise ValueError(
                    f"the checkpoint {self._checkpoint} does not match this run: evaluation "
                    f"{index} was at {logged.design.tolist()}, now at {flat.tolist()}; "
                    "delete the checkpoint to start afresh"
                )
            self.log.append(logged)
            self.replayed_seconds += logged.seconds
            return logged
        phis = self._phis_for_step(step)
        design = jnp.asarray(flat.astype(self._dtype))
        start = time.perf_counter()
        value, grad, parts = self._compiled(design, phis)
        evaluation = Evaluation(
            design=flat,
            objective=float(value),
            mean=float(parts.mean),
            variance=float(parts.variance),
            gradient=np.asarray(grad, dtype=np.float64),
            seconds=time.perf_counter() - start,
            terms=tuple(float(term) for term in np.asarray(parts.terms)),
        )
        if not (np.isfinite(evaluation.objective) and np.all(np.isfinite(evaluation.gradient))):
            values = {name: np.asarray(vector) for name, vector in parts.values.items()}
            self._raise_nonfinite(flat, design, phis, values, evaluation)
        self.log.append(evaluation)
        return evaluation

    @property
    def replaying(self) -> bool:
        """Whether the log still holds evaluations from the checkpoint to replay."""
        return len(self.log) < len(self.replay)

    def best(self) -> Evaluation:
        """The evaluation with the lowest objective so far."""
        return min(self.log, key=lambda evaluation: evaluation.objective)

    def lookup(self, flat: np.ndarray) -> Evaluation | None:
        """The most recent evaluation at exactly this design, if any."""
        flat = np.asarray(flat, dtype=np.float64)
        for evaluation in reversed(self.log):
            if np.array_equal(evaluation.design, flat):
                return evaluation
        return None

    def save(self) -> None:
        """Write the log to the checkpoint atomically (a no-op without a checkpoint)."""
        if self._checkpoint is None or not self.log or self.replaying:
            return
        atomic_write_npz(
            self._checkpoint,
            settings=np.array(json.dumps(self._settings, sort_keys=True)),
            designs=np.stack([e.design for e in self.log]),
            gradients=np.stack([e.gradient for e in self.log]),
            scalars=np.array([[e.objective, e.mean, e.variance, *e.terms] for e in self.log]),
            seconds=np.array([e.seconds for e in self.log]),
        )

    def _raise_nonfinite(
        self,
        flat: np.ndarray,
        design: jax.Array,
        phis: Exogenous,
        values: Mapping[str, np.ndarray],
        evaluation: Evaluation,
    ) -> None:
        names = self._entry_names or tuple(f"theta[{i}]" for i in range(flat.size))
        # The cost first, then the other metrics the risk reads: the first non-finite one.
        bad_metrics = [
            (name, np.flatnonzero(~np.isfinite(values[name])))
            for name in sorted(values, key=lambda name: (name != "cost", name))
        ]
        bad_metrics = [(name, where) for name, where in bad_metrics if where.size]
        if bad_metrics:
            metric, samples = bad_metrics[0]
            label = "the cost" if metric == "cost" else f"the metric {metric!r}"
            what = f"{label} is non-finite for {samples.size} samples"
        else:
            bad = ~np.isfinite(np.asarray(self._diagnose(design, phis)))
            samples = np.flatnonzero(bad.any(axis=1))
            entries = [names[i] for i in np.flatnonzero(bad.any(axis=0))]
            what = (
                f"the gradient is non-finite for {samples.size} samples, in "
                + ", ".join(entries[:12])
                + (" ..." if len(entries) > 12 else "")
            )
        if samples.size:
            listed = ", ".join(str(i) for i in samples[:20]) + (" ..." if samples.size > 20 else "")
            draws = "; ".join(
                f"sample {i}: {format_draw(phis, i)}" for i in samples[:_SHOWN_SAMPLES]
            )
            what += f" ({listed}); the first ones' draws: {draws}"
        else:
            what = "every sample's metrics and gradient are finite, the risk of the batch is not"
        self.save()
        raise NonFiniteObjectiveError(
            f"non-finite objective at iteration {self.iteration} (evaluation {len(self.log)}): "
            f"{what}. Objective {evaluation.objective}, design "
            f"{format_entries(names, flat, limit=24)}. "
            "Check the simulator for divisions by zero or unbounded states at this design, "
            "or tighten the bounds."
        )


def _load_log(path: Path, settings: dict[str, Any], terms: Sequence[str]) -> list[Evaluation]:
    try:
        with np.load(path) as data:
            saved = json.loads(str(data["settings"]))
            designs, gradients, scalars = data["designs"], data["gradients"], data["scalars"]
            # A checkpoint saved before evaluation times were kept: its evaluations count 0 s.
            seconds = data["seconds"] if "seconds" in data.files else np.zeros(len(designs))
    except (OSError, KeyError, ValueError) as error:
        raise ValueError(
            f"cannot read checkpoint {path}: {error}; delete it to start afresh"
        ) from None
    expected = json.loads(json.dumps(settings, sort_keys=True))
    if "problem" not in expected:  # a caller without a fingerprint checks none
        saved.pop("problem", None)
    if saved != expected:
        differ = sorted(k for k in set(saved) | set(expected) if saved.get(k) != expected.get(k))
        what = f"different {', '.join(k for k in differ if k != 'problem')}"
        if "problem" in differ:
            if not isinstance(saved.get("problem"), Mapping):
                problem = "it was saved without a problem fingerprint, by an older assay"
            else:
                found = fingerprint_differences(
                    saved["problem"], expected["problem"], "the checkpoint", "this problem"
                )
                problem = f"another problem: {'; '.join(found)}"
            what = problem if differ == ["problem"] else f"{what}; {problem}"
        raise ValueError(
            f"checkpoint {path} belongs to another run ({what}); "
            "use another checkpoint path or delete it"
        )
    if scalars.shape[1] == 3 and scalars.shape[1] != 3 + len(terms):
        # Saved before the terms were: its risk was mean + weight * variance of the cost.
        columns = {"mean": 1, "variance": 2}
        scalars = np.concatenate([scalars, scalars[:, [columns[t] for t in terms]]], axis=1)
    if scalars.shape[1] != 3 + len(terms):
        raise ValueError(
            f"checkpoint {path} holds {scalars.shape[1] - 3} risk terms where this run has "
            f"{len(terms)} ({', '.join(terms)}); delete it to start afresh"
        )
    return [
        Evaluation(
            design=d,
            objective=s[0],
            mean=s[1],
            variance=s[2],
            gradient=g,
            seconds=t,
            terms=tuple(float(value) for value in s[3:]),
        )
        for d, g, s, t in zip(designs, gradients, scalars, seconds, strict=True)
    ]
