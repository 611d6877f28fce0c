"""`repair`: alternate a failure-mode search on the design and a design step against what it
found, as RADIUM does (Dawson and Fan's successor of the paper), then check the result.

Round r searches the current design for failures with `falsify` (key `fold_in(fold_in(key, 0),
r)`) and keeps at most `keep` of its failing draws, added to those of earlier rounds: a design
must keep holding against every failure found so far, not only the last round's. The design
step then takes `iterations` Adam steps (Optax; `learning_rate` in units of each entry's
typical size; projected onto the design's bounds; the best iterate by J is kept) on

    J(θ) = mean_i cost(θ, φ_i) + weight · mean_k s · softplus((metric(θ, φ_k) - threshold) / s),

the mean cost over a sample set of `samples` draws (from `fold_in(key, 1)`, the same every
round) plus the smoothed excess of the metric over the threshold on the kept failures φ_k; s is
`scale`, else the softplus width of the first round's search (0.05 times the metric's spread
over its pilot draws). A round whose search finds no failure ends the repair early: there is
nothing left to repair against.

At the end the design before and after are checked alike, on draws neither the search nor the
step saw: the mean cost over a fresh sample set of `samples` draws (`fold_in(key, 4)`), the
failure probability by crude Monte Carlo (`failure_probability(method="mc")`, key
`fold_in(key, 2)`, an exact interval) and, unless `certificate=False`, a certificate of the
metric (`certify`, key `fold_in(key, 3)`). Both designs see the same draws, so the comparison
is paired.

A `checkpoint` (a `.npz` file) is written atomically after every round with the designs, the
kept failures and the rounds' figures; a repair given the same file resumes after its last
round and reaches the same result (given more `rounds`, it goes on; given fewer, it keeps the
first ones), and a file of another repair (other settings or another problem) is refused,
saying what differs.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from assay._batch import check_key
from assay._io import atomic_write_npz
from assay._types import Design, Key
from assay.certify.certificate import Certificate, certify
from assay.certify.records import Record
from assay.certify.storing import store_differences
from assay.failure._checks import (
    check_design,
    confidence_level,
    finite_number,
    positive,
    positive_integer,
)
from assay.failure.falsify import falsify
from assay.failure.probability import failure_probability
from assay.failure.result import FailureProbability
from assay.fingerprint import problem_fingerprint
from assay.optimize.scipy import automatic_scale
from assay.problem import DesignProblem

__all__ = ["Repair", "RepairCheck", "RepairRound", "repair"]

_LOGGER = logging.getLogger("assay.failure")


@dataclass(frozen=True)
class RepairRound(Record):
    """One round of `repair`: the search on the round's design, then the design step.

    Attributes:
        round: the round's number, from 0.
        found: the distinct failing draws the search found on the round's design.
        kept: the failures the step held the design against (this round's and earlier ones').
        search_simulations: the simulations the search ran.
        objective_before: J at the round's design (NaN when no step was taken).
        objective_after: J at the step's design (NaN when no step was taken).
        mean_cost: the mean cost over the sample set at the step's design.
        penalty: the mean smoothed excess over the kept failures at the step's design.
        iterations: the Adam steps of the design step (0 when none was taken).
        design: the flat design after the round (as `problem.flatten`).
    """

    round: int
    found: int
    kept: int
    search_simulations: int
    objective_before: float
    objective_after: float
    mean_cost: float
    penalty: float
    iterations: int
    design: np.ndarray


@dataclass(frozen=True)
class RepairCheck(Record):
    """A design checked on fresh draws: its failure probability and its certificate.

    Attributes:
        mean_cost: the mean cost over a fresh sample set of `samples` draws.
        failure: the crude Monte Carlo failure probability with its exact interval.
        certificate: the certificate of the metric (None with `certificate=False`).
    """

    mean_cost: float
    failure: FailureProbability
    certificate: Certificate | None


@dataclass(frozen=True)
class Repair(Record):
    """What `repair` did and how the design holds up before and after.

    Attributes:
        metric: the metric a failure is a run above the threshold of.
        threshold: the threshold.
        weight: the penalty's weight in the step's objective.
        scale: the softplus width s, in the metric's units.
        rounds: every round, in order.
        stopped: why the repair ended: "rounds" (all were run) or "no failure found".
        initial: the flat design repaired.
        design: the flat repaired design (`problem.unflatten(design)` is the pytree).
        before: the initial design checked.
        after: the repaired design checked on the same draws.
    """

    metric: str
    threshold: float
    weight: float
    scale: float
    rounds: tuple[RepairRound, ...]
    stopped: str
    initial: np.ndarray
    design: np.ndarray
    before: RepairCheck
    after: RepairCheck


def repair(
    problem: DesignProblem,
    design: Design,
    *,
    key: Key,
    metric: str,
    threshold: float,
    rounds: int = 3,
    weight: float = 1.0,
    scale: float | None = None,
    samples: int = 512,
    iterations: int = 50,
    learning_rate: float = 0.05,
    keep: int = 64,
    method: str = "mala",
    chains: int = 32,
    steps: int = 400,
    simulations: int = 100_000,
    confidence: float = 0.95,
    certificate: bool | Mapping[str, Any] = True,
    checkpoint: str | Path | None = None,
) -> Repair:
    """Repair `design` against the failures a search finds on it, then check both designs.

    The module docstring of `assay.failure.repair` gives the rounds, the objective, the keys
    and the checks; docs/failure.md shows it on the AGV case.

    Args:
        problem: the design problem; every varying exogenous name needs a continuous support.
        design: the design to repair (a pytree like `problem.design`, inside its bounds).
        key: the random key (assay never defaults one).
        metric: `"cost"` or a name in `problem.metrics`.
        threshold: a failure is a run whose metric is above this finite number.
        rounds: the most search-and-step rounds.
        weight: the penalty's weight against the mean cost (positive).
        scale: the softplus width s in the metric's units (default: the first search's).
        samples: the sample set of the mean cost.
        iterations: the Adam steps of each design step.
        learning_rate: Adam's step, in units of each entry's typical size (half its box, else
            its initial size).
        keep: the most failing draws of each round kept for the steps.
        method, chains, steps: the search's (`falsify`).
        simulations: the crude Monte Carlo runs of each check.
        confidence: the checks' interval confidence, in (0, 1).
        certificate: True certifies both designs with `certify`'s defaults, a mapping with
            those options (`{"blocks": 200, "block_size": 500}`), False not at all.
        checkpoint: a `.npz` file written after every round; an existing one resumes.

    Returns:
        The rounds, the repaired design and both designs checked.

    Raises:
        ValueError: an argument is invalid (the message says which and what to pass), the
            checkpoint belongs to another repair, or the objective is not finite.

    Example:
        A gain θ in [0.1, 3] that costs (θ - 1.5)² and fails when θ a > 2, a ~ N(0, 1):

        >>> problem = assay.DesignProblem(
        ...     jnp.array([1.5]), exogenous={"a": dist.Normal(0.0, 1.0)},
        ...     simulate=lambda theta, phi: {"x": theta[0] * phi["a"], "theta": theta[0]},
        ...     cost=lambda trace: (trace["theta"] - 1.5) ** 2,
        ...     metrics={"x": lambda trace: trace["x"]},
        ...     lower=jnp.array([0.1]), upper=jnp.array([3.0]))
        >>> result = assay.repair(
        ...     problem, problem.design, key=jax.random.key(0), metric="x", threshold=2.0,
        ...     rounds=2, samples=64, chains=8, steps=60, simulations=4000, certificate=False)
        >>> result.before.failure.estimate, result.after.failure.estimate  # 9.1% and 1.1%
        (0.089, 0.012)
    """
    check_key(key)
    if not isinstance(metric, str):
        raise ValueError(f"metric must be a metric's name, got {metric!r}")
    problem.metric(metric)
    threshold = finite_number(threshold, "threshold", "a failure is a run above it")
    check_design(problem, design)
    rounds = positive_integer(rounds, "rounds")
    weight = positive(weight, "weight", "the penalty's weight against the mean cost")
    if scale is not None:
        scale = positive(scale, "scale", "the softplus width in the metric's units")
    samples = positive_integer(samples, "samples")
    iterations = positive_integer(iterations, "iterations")
    learning_rate = positive(learning_rate, "learning_rate", "Adam's step in typical sizes")
    keep = positive_integer(keep, "keep")
    simulations = positive_integer(simulations, "simulations")
    confidence = confidence_level(confidence)
    options = _certificate_options(certificate)
    identity = {
        "key": np.asarray(jax.random.key_data(key)).ravel().tolist(),
        "metric": metric,
        "threshold": threshold,
        "weight": weight,
        "scale": scale,
        "samples": samples,
        "iterations": iterations,
        "learning_rate": learning_rate,
        "keep": keep,
        "search": {"method": method, "chains": chains, "steps": steps},
        "initial": np.asarray(problem.flatten(design), np.float64).tolist(),
        "problem": problem_fingerprint(problem),
    }
    path = None if checkpoint is None else Path(checkpoint)
    state = _read_checkpoint(path, identity) if path is not None else None
    done, kept, width = state if state is not None else ([], None, scale)
    if len(done) > rounds:  # a checkpoint of a longer repair: its first rounds are this one's
        done = done[:rounds]
        kept = jax.tree.map(lambda leaf: leaf[: done[-1].kept], kept)
    phis = problem.sample_exogenous(jax.random.fold_in(key, 1), samples)
    current = problem.unflatten(done[-1].design) if done else design
    stopped = "rounds"
    if done and done[-1].found == 0:
        stopped = "no failure found"
    while stopped == "rounds" and len(done) < rounds:
        number = len(done)
        found = falsify(
            problem,
            current,
            key=jax.random.fold_in(jax.random.fold_in(key, 0), number),
            metric=metric,
            threshold=threshold,
            method=method,
            chains=chains,
            steps=steps,
        )
        width = found.scale if width is None else width
        if found.failures == 0:
            done.append(_unstepped(problem, current, number, found.simulations, kept))
            stopped = "no failure found"
            _LOGGER.info("repair round %d: the search found no failure; stopping", number)
        else:
            fresh = _spread(found.exogenous, found.failures, keep)
            kept = fresh if kept is None else jax.tree.map(_stack, kept, fresh)
            step = _step(problem, current, phis, kept, metric, threshold, weight, width)
            done.append(step(number, found.failures, found.simulations, iterations, learning_rate))
            current = problem.unflatten(done[-1].design)
            _LOGGER.info(
                "repair round %d: %d failures found, %d kept, objective %.6g -> %.6g",
                number,
                found.failures,
                done[-1].kept,
                done[-1].objective_before,
                done[-1].objective_after,
            )
        if path is not None:
            _write_checkpoint(path, identity, done, kept, width)
    rate_key, certify_key = jax.random.fold_in(key, 2), jax.random.fold_in(key, 3)
    fresh_phis = problem.sample_exogenous(jax.random.fold_in(key, 4), samples)

    def check(checked: Design) -> RepairCheck:
        rate = failure_probability(
            problem,
            checked,
            key=rate_key,
            metric=metric,
            threshold=threshold,
            simulations=simulations,
            confidence=confidence,
        )
        bound = None
        if options is not None:
            bound = certify(problem, checked, key=certify_key, metric=metric, **options)
        mean_cost = float(jnp.mean(problem.evaluate(checked, fresh_phis, "cost")))
        return RepairCheck(mean_cost=mean_cost, failure=rate, certificate=bound)

    return Repair(
        metric=metric,
        threshold=threshold,
        weight=weight,
        scale=float(math.nan if width is None else width),
        rounds=tuple(done),
        stopped=stopped,
        initial=np.asarray(problem.flatten(design), np.float64),
        design=np.asarray(problem.flatten(current), np.float64),
        before=check(design),
        after=check(current),
    )


def _certificate_options(certificate: bool | Mapping[str, Any]) -> dict[str, Any] | None:
    """`certify`'s options for the checks, or None for none; the metric is repair's own."""
    if certificate is True:
        return {}
    if certificate is False:
        return None
    if not isinstance(certificate, Mapping):
        raise ValueError(
            f"certificate must be True, False or a mapping of certify's options, got "
            f"{certificate!r}"
        )
    if "metric" in certificate or "key" in certificate:
        raise ValueError(
            "certificate's options cannot set the metric or the key: the certificate is of "
            "repair's metric, drawn from fold_in(key, 3); leave them out"
        )
    return dict(certificate)


def _spread(exogenous: Mapping[str, np.ndarray], count: int, keep: int) -> dict[str, Any]:
    """At most `keep` of `count` failing draws, spread evenly over them."""
    chosen = np.unique(np.linspace(0, count - 1, min(count, keep)).round().astype(int))
    return {name: jnp.asarray(value[chosen]) for name, value in exogenous.items()}


def _stack(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.concatenate([a, b])


def _count(draws: Any) -> int:
    return 0 if draws is None else int(jax.tree.leaves(draws)[0].shape[0])


def _unstepped(
    problem: DesignProblem, design: Design, number: int, simulations: int, kept: Any
) -> RepairRound:
    """A round whose search found no failure: the design stays."""
    return RepairRound(
        round=number,
        found=0,
        kept=_count(kept),
        search_simulations=int(simulations),
        objective_before=math.nan,
        objective_after=math.nan,
        mean_cost=math.nan,
        penalty=math.nan,
        iterations=0,
        design=np.asarray(problem.flatten(design), np.float64),
    )


def _step(
    problem: DesignProblem,
    design: Design,
    phis: Any,
    failures: Any,
    metric: str,
    threshold: float,
    weight: float,
    width: float,
) -> Any:
    """The design step of a round from `design`, as a function of the round's number, the
    failures the search found, its simulations, the most iterations and the learning rate.

    Adam (Optax) on y = x / `automatic_scale` (each entry in units of its typical size, as
    L-BFGS-B's "auto" scale), projected onto the bounds after every step; the step's design is
    the best iterate by J, so J never rises. A first-order step, because J inherits the
    simulator's kinks (the AGV's navigation function), on which L-BFGS-B's line search stalls
    at its first iteration.
    """
    dtype = problem.flatten(problem.design).dtype
    x0 = np.asarray(problem.flatten(design), np.float64)
    lower, upper = (np.asarray(bound, np.float64) for bound in problem.flat_bounds())
    size = automatic_scale(x0, lower, upper)

    def parts(y: jax.Array) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
        candidate = problem.unflatten((y * size).astype(dtype))
        mean_cost = jnp.mean(problem.evaluate(candidate, phis, "cost"))
        excess = (problem.evaluate(candidate, failures, metric) - threshold) / width
        penalty = jnp.mean(width * jax.nn.softplus(excess))
        return mean_cost + weight * penalty, (mean_cost, penalty)

    compiled = jax.jit(jax.value_and_grad(parts, has_aux=True))

    def evaluate(y: np.ndarray) -> tuple[float, float, float, np.ndarray]:
        (value, (mean_cost, penalty)), gradient = compiled(jnp.asarray(y))
        value, gradient = float(value), np.asarray(gradient, np.float64)
        if not (math.isfinite(value) and np.all(np.isfinite(gradient))):
            raise ValueError(
                f"the repair objective is not finite at the design {(y * size).tolist()} "
                f"(value {value}); make the cost and the metric finite on the sample set and "
                "the failures, or pass a larger scale"
            )
        return value, float(mean_cost), float(penalty), gradient

    def run(
        number: int, found: int, simulations: int, iterations: int, learning_rate: float
    ) -> RepairRound:
        optimizer = optax.adam(learning_rate)
        y = x0 / size
        state = optimizer.init(jnp.asarray(y))
        current = evaluate(y)
        initial, best, best_y = current[0], current, y
        for _ in range(iterations):
            updates, state = optimizer.update(jnp.asarray(current[3]), state)
            y = np.clip(y + np.asarray(updates, np.float64), lower / size, upper / size)
            current = evaluate(y)
            if current[0] < best[0]:
                best, best_y = current, y
        value, mean_cost, penalty, _ = best
        return RepairRound(
            round=number,
            found=int(found),
            kept=_count(failures),
            search_simulations=int(simulations),
            objective_before=initial,
            objective_after=value,
            mean_cost=mean_cost,
            penalty=penalty,
            iterations=int(iterations),
            design=best_y * size,
        )

    return run


def _write_checkpoint(
    path: Path, identity: Mapping[str, Any], done: list[RepairRound], kept: Any, width: Any
) -> None:
    """The rounds so far, atomically: their figures, the kept failures and the width."""
    arrays = {f"kept.{name}": np.asarray(value) for name, value in (kept or {}).items()}
    atomic_write_npz(
        path,
        identity=np.asarray(json.dumps(identity, sort_keys=True)),
        rounds=np.asarray(json.dumps([r.to_dict() for r in done])),
        width=np.asarray(math.nan if width is None else width),
        **arrays,
    )


def _read_checkpoint(
    path: Path, identity: Mapping[str, Any]
) -> tuple[list[RepairRound], Any, float | None] | None:
    """The rounds, kept failures and width of a checkpoint of this repair; None if none."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            stored = json.loads(str(data["identity"]))
            done = [RepairRound.from_dict(r) for r in json.loads(str(data["rounds"]))]
            width = float(data["width"])
            kept = {
                name[len("kept.") :]: jnp.asarray(data[name])
                for name in data.files
                if name.startswith("kept.")
            }
    except (OSError, KeyError, ValueError) as error:
        raise ValueError(
            f"checkpoint {str(path)!r} is not a repair checkpoint written by assay ({error}); "
            "delete it or pass another checkpoint"
        ) from None
    different = store_differences(stored, json.loads(json.dumps(identity, sort_keys=True)))
    if different:
        raise ValueError(
            f"checkpoint {str(path)!r} belongs to another repair ({'; '.join(different)}); "
            "delete it to start afresh, or pass another checkpoint"
        )
    return done, (kept or None), (None if math.isnan(width) else width)
