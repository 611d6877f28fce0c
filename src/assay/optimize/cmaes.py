"""CMA-ES then L-BFGS-B: a global search of the sample-average objective, polished by gradients.

The covariance matrix adaptation evolution strategy comes from the `cmaes` package: it is
maintained, pure Python on NumPy, and asks for one candidate at a time and is told their values
(ask and tell), so every candidate goes through assay's `Evaluator` and so into the evaluation
log and the checkpoint like any other method's designs.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, Literal

import cmaes
import numpy as np

from assay.optimize.lbfgsb import LBFGSB
from assay.optimize.method import Method, Minimization, is_positive_number
from assay.optimize.result import Outcome, Status
from assay.optimize.scipy import automatic_scale

_SEEDS = 2**32
"""The seeds `cmaes.CMA` takes (NumPy's `RandomState`): integers in [0, 2**32)."""


@dataclasses.dataclass(frozen=True)
class CMAES(Method):
    """CMA-ES, then L-BFGS-B from the best design it found (`method="cma-es+L-BFGS-B"`).

    For an objective with several local minima, where L-BFGS-B alone goes to the one nearest
    the initial design. The search starts as a normal distribution around the initial design
    with standard deviation `sigma` in each entry, adapts its mean, step and covariance over
    `generations` generations of `population` candidates, and hands the best design evaluated
    (the initial one included) to `LBFGSB(tolerance, scale)`. Box bounds hold in both phases:
    the `cmaes` package draws a candidate again until it lies in the box (clipping it after
    100 draws), and an infinite bound simply never excludes one.

    Iterations: each generation is one iteration (one `IterationRecord`, at the best design so
    far), and the polish takes the iterations of `max_iterations` the generations left. The
    search ends early, leaving the polish more, when the package's stopping test passes (the
    distribution has collapsed or the values no longer differ). A run whose generations use
    every iteration ends `Status.MAX_ITERATIONS` without a polish; otherwise the status is the
    polish's (L-BFGS-B's STALLED compares with the run's initial design). The evaluator
    computes each candidate's gradient as well, which the search does not need: a generation
    costs `population` gradient evaluations.

    The candidates are drawn from `seed` alone, and the objective is deterministic (one fixed
    sample set), so a run asks for the same designs in the same order every time: two runs are
    the same bits, and a checkpoint resumes to them.

    Attributes:
        population: candidates per generation, >= 4 (None: the package's 4 + floor(3 ln n)
            for n design entries).
        sigma: the initial standard deviation of the search, in units of each entry's typical
            size (half its box where bounded, else its initial |value|; `automatic_scale`), or
            of the design's own units with `scale=None`.
        generations: the most generations of the search.
        seed: the seed of the search's random draws, an integer in [0, 2**32).
        tolerance: the polish's SciPy `tol` (None: L-BFGS-B's default).
        scale: "auto" (both phases in units of each entry's typical size) or None (the
            design's own units).

    Example:
        >>> method = assay.CMAES(generations=5, seed=1)
        >>> result = assay.optimize(
        ...     toy_problem, key=jax.random.key(0), samples=64, method=method, max_iterations=30
        ... )
        >>> result.status, result.method, result.iterations > 5
        (<Status.CONVERGED: 'converged'>, 'cma-es+L-BFGS-B', True)
        >>> result.message  # doctest: +ELLIPSIS
        'CMA-ES: 5 generations of 4 (the generation limit), best ...; L-BFGS-B: CONVERGENCE: ...'
    """

    population: int | None = None
    sigma: float = 0.5
    generations: int = 50
    seed: int = 0
    tolerance: float | None = None
    scale: Literal["auto"] | None = "auto"

    name: ClassVar[str] = "cma-es+L-BFGS-B"

    def __post_init__(self) -> None:
        population = self.population
        if population is not None and not (_is_integer(population) and population >= 4):
            raise ValueError(
                "population must be None (the default, 4 + floor(3 ln n)) or an integer >= 4 "
                f"(CMA-ES recombines the best half of each generation), got {population!r}"
            )
        sigma = self.sigma
        if not is_positive_number(sigma):
            raise ValueError(
                f"sigma must be a finite number > 0 (the initial step, in typical sizes), "
                f"got {sigma!r}"
            )
        if not (_is_integer(self.generations) and self.generations >= 1):
            raise ValueError(f"generations must be an integer >= 1, got {self.generations!r}")
        if not (_is_integer(self.seed) and 0 <= self.seed < _SEEDS):
            raise ValueError(f"seed must be an integer in [0, 2**32), got {self.seed!r}")
        # tolerance and scale are the polish's: L-BFGS-B checks them, with its own messages.
        LBFGSB(tolerance=self.tolerance, scale=self.scale)

    @property
    def polish(self) -> LBFGSB:
        """The L-BFGS-B method that polishes the search's best design."""
        return LBFGSB(tolerance=self.tolerance, scale=self.scale)

    def settings(self) -> dict[str, Any]:
        """The options, by name: `tolerance` and `scale` in their recorded places, then
        `population`, `sigma`, `generations` and `seed`."""
        return {
            "tolerance": self.tolerance,
            "scale": self.scale,
            "population": None if self.population is None else int(self.population),
            "sigma": float(self.sigma),
            "generations": int(self.generations),
            "seed": int(self.seed),
        }

    def run(self, task: Minimization) -> Outcome:
        """The search, then the polish from its best design; see `Method.run`."""
        evaluator, lower, upper = task.evaluator, task.lower, task.upper
        scale = (
            automatic_scale(task.x0, lower, upper)
            if self.scale == "auto"
            else np.ones_like(task.x0)
        )
        # The search works on y = x / scale; scale is a power of two, so x = y * scale exactly.
        bounded = np.isfinite(lower) | np.isfinite(upper)
        search = cmaes.CMA(
            mean=task.x0 / scale,
            sigma=float(self.sigma),
            bounds=np.stack([lower / scale, upper / scale], axis=1) if bounded.any() else None,
            seed=int(self.seed),
            population_size=None if self.population is None else int(self.population),
        )
        best = evaluator.lookup(task.x0) or evaluator(task.x0)
        limit = min(int(self.generations), task.max_iterations)
        generation, reason = 0, "the generation limit"
        while generation < limit:
            candidates = []
            for _ in range(search.population_size):
                y = search.ask()
                evaluation = evaluator(y * scale)
                candidates.append((y, evaluation.objective))
                if evaluation.objective < best.objective:
                    best = evaluation
            search.tell(candidates)
            generation += 1
            if task.on_iteration(best.design):
                searched = _searched(generation, search.population_size)
                return Outcome(
                    best.design,
                    Status.STOPPED,
                    f"{searched}, best {best.objective:.6g}; stopped by callback",
                )
            if search.should_stop():
                reason = "its stopping test passed"
                break
        searched = _searched(generation, search.population_size)
        summary = f"{searched} ({reason}), best {best.objective:.6g}"
        remaining = task.max_iterations - generation
        if remaining < 1:
            return Outcome(
                best.design,
                Status.MAX_ITERATIONS,
                f"{summary}; no iterations left for L-BFGS-B (max_iterations="
                f"{task.max_iterations})",
            )
        polished = self.polish.run(
            dataclasses.replace(task, x0=best.design, max_iterations=remaining)
        )
        return Outcome(polished.design, polished.status, f"{summary}; L-BFGS-B: {polished.message}")


def _searched(generations: int, population: int) -> str:
    """What the search did, as the message starts: `"CMA-ES: 5 generations of 4"`."""
    plural = "" if generations == 1 else "s"
    return f"CMA-ES: {generations} generation{plural} of {population}"


def _is_integer(value: Any) -> bool:
    """Whether `value` is an integer (a Python or NumPy one), not a bool."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)
