"""`optimize`, the one entry function: the checks, one start or several, the result.

Every method runs through the same steps: the arguments and the risk are checked
(`assay.optimize.checks`), the sample set drawn once, the objective compiled once
(`assay.objective.make_value_and_grad`), each start run by its method with an `Evaluator` that
logs and checkpoints every evaluation (several starts together: `assay.optimize.multistart`),
and a risk with a tail measured on the held-out set (`assay.optimize.held_out`).
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from assay._sharding import shard_batch
from assay._types import Key
from assay.fingerprint import problem_fingerprint
from assay.objective import make_value_and_grad
from assay.optimize.checks import check_arguments, check_metrics_are_scalars, objective_risk
from assay.optimize.choice import CONSTRAINED_METHODS, UNSET, Unset, choose_method
from assay.optimize.compiled import constraint_functions, per_sample_gradients
from assay.optimize.evaluator import Evaluator
from assay.optimize.held_out import held_out_figures
from assay.optimize.method import Method, Minimization
from assay.optimize.multistart import best_of_starts, start_checkpoint, starts_seed
from assay.optimize.result import IterationRecord, OptimizeResult, Outcome, Status
from assay.optimize.starts import BatchedObjective, start_designs
from assay.problem import DesignProblem, check_key
from assay.risk import Risk

__all__ = ["optimize"]

logger = logging.getLogger(__name__)

_RECORDED_OPTIONS: dict[str, Any] = {
    "resample": False,
    "learning_rate": None,
    "tolerance": None,
    "scale": None,
}
"""The method options every run records in `settings` (and so in its checkpoint and
`optimize.json`), with these values where the method does not take them."""


def _tail_terms_text(terms: dict[str, float]) -> str:
    """The risk's terms beyond the cost's mean and variance, for an iteration's log line.

    Example:
        >>> _tail_terms_text({"mean": 1.0, "variance": 0.5, "cvar(0.99, cost)": 2.25})
        ', cvar(0.99, cost) 2.25'
        >>> _tail_terms_text({"mean": 1.0, "variance": 0.5})
        ''
    """
    return "".join(
        f", {name} {value:.6g}" for name, value in terms.items() if name not in ("mean", "variance")
    )


def optimize(
    problem: DesignProblem,
    *,
    key: Key,
    samples: int = 512,
    risk: Risk | str | None = None,
    variance_weight: float | None = None,
    method: str | Method = "L-BFGS-B",
    gradient: str = "ad",
    max_iterations: int = 100,
    starts: int = 1,
    tolerance: float | Unset | None = UNSET,
    learning_rate: float | Unset = UNSET,
    resample: bool | Unset = UNSET,
    chunk_size: int | None = None,
    scale: str | Unset | None = UNSET,
    checkpoint: str | Path | None = None,
    callback: Callable[[IterationRecord], bool | None] | None = None,
) -> OptimizeResult:
    """Minimize a risk of the cost and metrics over the design: mean + 0.1 variance by default.

    The sample set of exogenous parameters is drawn once from `key` and held fixed for the whole
    run (common random numbers: a sample-average approximation), so the objective the optimizer
    sees is deterministic and a quasi-Newton method can trust its line searches. With
    `method=Adam(resample=True)`, step k draws a fresh set from `fold_in(key, k)` instead.

    Args:
        problem: the design problem.
        key: the random key the sample set is drawn from (`jax.random.key(seed)`).
        samples: the number N of exogenous draws in the sample set.
        risk: what to minimize over the sample set, an `assay.risk.Risk`
            (`mean() + 0.1 * variance() + 2 * cvar(0.99, metric="max_estimation_error")`)
            or its text (`assay.risk.parse_risk`). None: `mean() + 0.1 * variance()`, the
            paper's objective (eq. 2). A risk with a CVaR term is also evaluated, at the initial
            and the optimized design, on a held-out sample set of the same size drawn from
            `fold_in(key, HELD_OUT_FOLD)` (`OptimizeResult.held_out`): a tail fitted to the
            sample set shows there (docs/risk.md).
        variance_weight: λ >= 0, the shorthand for `risk=mean() + λ * variance()`; give
            `risk` or `variance_weight`, not both.
        method: the method with its options: `LBFGSB(...)` (box bounds), `SLSQP(...)` or
            `TrustConstr(...)` (box bounds and `problem.constraints`), `Adam(...)` (Optax,
            box bounds by projection) or `CMAES(...)` (a CMA-ES global search, then L-BFGS-B);
            or its name ("L-BFGS-B", "SLSQP", "trust-constr", "adam", "cma-es+L-BFGS-B") for
            that method with its default options.
        gradient: "ad" for exact gradients by automatic differentiation, "fd" for central finite
            differences of the same objective (the paper's ablation).
        max_iterations: the most iterations (Adam: steps) to take.
        starts: K >= 1: optimize the given design and K - 1 others (`start_designs`: a Latin
            hypercube over the finite boxes, perturbations of the given design elsewhere,
            placed from `fold_in(key, STARTS_FOLD)`) on the same sample set. The starts run
            together, each in a thread of its own, their designs evaluated a round at a time
            in one batch of one compiled function; the result is the best start's, by
            objective, with every start's result in `OptimizeResult.starts` and the given
            design's initial figures. A checkpoint `run.npz` becomes one per start,
            `run.start-k.npz`. Not with a method that resamples (Adam(resample=True)).
        tolerance, learning_rate, resample, scale: shorthands for a method given by name:
            `method="adam", learning_rate=0.05` runs `Adam(learning_rate=0.05)`. Left out,
            the method's defaults apply. An option the method does not take (`learning_rate`
            with L-BFGS-B) is an error that names the method that takes it, and so is one
            given beside a method value, which holds its own.
        chunk_size: simulate this many samples at a time to bound memory (None: all at once).
        checkpoint: a file where the run's evaluations are saved after every iteration; if it
            exists, the run replays it and continues, reaching the same result as an
            uninterrupted run. The resumed run's times count each replayed evaluation at the
            time it took when it was made, so they add up the sessions' work.
        callback: called with an `IterationRecord` after every iteration; returning True stops
            (that start only, with `starts`: the record's `start` says which; calls are
            serialized, from the starts' threads).

    Returns:
        An `OptimizeResult`. Ctrl-C returns the best design so far with
        `Status.INTERRUPTED` (and the checkpoint saved).

    Raises:
        ValueError: for bad arguments (a risk on a metric the problem lacks or one that is not
            a scalar, a CVaR tail of less than one run, ...), checked before any simulation;
            and `NonFiniteObjectiveError` (a ValueError) when the objective or gradient is NaN
            or infinite, naming the iteration, design, metric and samples.

    Example:
        >>> import jax, jax.numpy as jnp, numpyro.distributions as dist
        >>> problem = assay.DesignProblem(
        ...     jnp.array([0.0]),
        ...     exogenous={"phi": dist.Normal(0.0, 1.0)},
        ...     simulate=lambda theta, phi: theta[0],
        ...     cost=lambda x: (x - 1.0) ** 2,
        ... )
        >>> result = assay.optimize(problem, key=jax.random.key(0), samples=4)
        >>> round(float(result.design[0]), 3), result.status
        (1.0, <Status.CONVERGED: 'converged'>)
        >>> result = assay.optimize(
        ...     problem, key=jax.random.key(0), samples=4, method=assay.LBFGSB(tolerance=1e-12)
        ... )
        >>> result.method, result.settings["tolerance"]
        ('L-BFGS-B', 1e-12)
    """
    started = time.perf_counter()
    check_arguments(problem, samples, gradient, max_iterations, starts)
    risk = objective_risk(problem, samples, risk, variance_weight)
    method = choose_method(
        method, tolerance=tolerance, learning_rate=learning_rate, resample=resample, scale=scale
    )
    if problem.constraints is not None and not method.constrained:
        raise ValueError(
            f"method {method.name!r} cannot honour problem.constraints; use one of "
            f"{list(CONSTRAINED_METHODS)}, or remove the constraints"
        )
    if starts > 1 and method.resamples:
        raise ValueError(
            f"starts={starts} needs one fixed sample set for every start, but {method!r} draws "
            "a fresh one each step; use resample=False, or starts=1"
        )
    key = check_key(key)
    x0 = np.asarray(problem.flatten(problem.design), dtype=np.float64)
    lower, upper = problem.flat_bounds()
    fixed = problem.sample_exogenous(key, samples)
    check_metrics_are_scalars(problem, fixed, risk)

    fixed = shard_batch(fixed)

    def phis_for_step(step: int) -> Any:
        if method.resamples:
            return shard_batch(problem.sample_exogenous(jax.random.fold_in(key, step), samples))
        return fixed

    options = {**_RECORDED_OPTIONS, **method.settings()}
    settings = {
        "method": method.name,
        "gradient": gradient,
        "samples": int(samples),
        "variance_weight": risk.variance_weight,
        "risk": str(risk),
        "resample": options.pop("resample"),
        "learning_rate": options.pop("learning_rate"),
        "key": np.asarray(jax.random.key_data(key)).ravel().tolist(),
        "initial_design": x0.tolist(),
        "max_iterations": int(max_iterations),
        "tolerance": options.pop("tolerance"),
        "scale": options.pop("scale"),
        # What the objective computes in: the design's dtype (float32 unless JAX's 64-bit
        # mode was on when it was made).
        "precision": "double" if problem.flatten(problem.design).dtype == np.float64 else "single",
        **options,  # the options of a method other than the built-in ones
    }
    # What a checkpoint must match. A risk that `variance_weight` says whole is recorded by
    # that weight alone, as checkpoints were before risks, so that those still resume.
    identity = {k: v for k, v in settings.items() if k != "max_iterations"}
    if risk.variance_weight is not None:
        del identity["risk"]
    term_names = tuple(str(term) for _, term in risk.terms)
    function = make_value_and_grad(problem, risk, gradient, chunk_size)
    example = np.asarray(problem.flatten(problem.design))
    common: dict[str, Any] = dict(
        diagnose=per_sample_gradients(problem, risk),
        entry_names=problem.entry_names,
        fingerprint=problem_fingerprint(problem),
        terms=term_names,
    )
    constraints = constraint_functions(problem) if method.constrained else None
    stop = threading.Event()  # set: the other starts stop at their next iteration
    interrupt = threading.Event()  # set: Ctrl-C reached the main thread; each start stops
    callback_lock = threading.Lock()

    def run_start(start: int, evaluator: Evaluator, x0: np.ndarray) -> OptimizeResult:
        """One start's optimization from `x0`, logged by `evaluator`."""
        history: list[IterationRecord] = []

        def on_iteration(x: np.ndarray) -> bool:
            evaluation = evaluator.lookup(x) or evaluator(x)
            record = IterationRecord(
                iteration=len(history) + 1,
                objective=evaluation.objective,
                mean=evaluation.mean,
                variance=evaluation.variance,
                gradient_norm=float(np.linalg.norm(evaluation.gradient)),
                evaluations=len(evaluator.log),
                elapsed=time.perf_counter() - started + evaluator.replayed_seconds,
                terms=dict(zip(term_names, evaluation.terms, strict=True)),
                start=start,
            )
            history.append(record)
            evaluator.iteration = len(history)
            evaluator.save()
            logger.info(
                "%siteration %d: objective %.6g (mean %.6g, variance %.6g%s), |gradient| %.3g, "
                "%.1f s",
                f"start {start}, " if starts > 1 else "",
                record.iteration,
                record.objective,
                record.mean,
                record.variance,
                _tail_terms_text(record.terms),
                record.gradient_norm,
                record.elapsed,
            )
            if interrupt.is_set():
                raise KeyboardInterrupt
            with callback_lock:
                asked = bool(callback(record)) if callback is not None else False
            return asked or stop.is_set()

        interrupted = False
        try:
            evaluator(x0)
            outcome = method.run(
                Minimization(evaluator, x0, lower, upper, constraints, max_iterations, on_iteration)
            )
        except KeyboardInterrupt:
            interrupted = True
            evaluator.save()
            outcome = Outcome(
                evaluator.best().design,
                Status.INTERRUPTED,
                "interrupted; run again with the same checkpoint to resume"
                if checkpoint is not None
                else "interrupted",
            )
        x = outcome.design
        final = evaluator.lookup(x) or (evaluator.best() if interrupted else evaluator(x))
        evaluator.save()
        initial = evaluator.log[0]
        return OptimizeResult(
            design=problem.unflatten(jnp.asarray(x.astype(example.dtype))),
            objective=final.objective,
            mean=final.mean,
            variance=final.variance,
            initial_objective=initial.objective,
            initial_mean=initial.mean,
            initial_variance=initial.variance,
            iterations=len(history),
            evaluations=len(evaluator.log),
            success=outcome.status is Status.CONVERGED,
            status=outcome.status,
            message=outcome.message,
            history=tuple(history),
            compile_time=evaluator.compile_time,
            run_time=time.perf_counter() - started + evaluator.replayed_seconds,
            method=method.name,
            gradient=gradient,
            settings={**settings, "initial_design": x0.tolist()},
            risk=str(risk),
            terms=dict(zip(term_names, final.terms, strict=True)),
            initial_terms=dict(zip(term_names, initial.terms, strict=True)),
            held_out=None,
            starts=(),
        )

    if starts == 1:
        evaluator = Evaluator(function, phis_for_step, example, identity, checkpoint, **common)
        result = run_start(0, evaluator, x0)
    else:
        result = best_of_starts(
            [
                (k, design, start_checkpoint(checkpoint, k))
                for k, design in enumerate(
                    start_designs(x0, lower, upper, starts, starts_seed(key))
                )
            ],
            BatchedObjective(function, fixed, example, starts),
            lambda k, design, path, batch: Evaluator(
                batch.slot(k),
                phis_for_step,
                example,
                {**identity, "initial_design": design.tolist(), "start": k},
                path,
                compiled=True,
                **common,
            ),
            run_start,
            stop,
            interrupt,
        )
        result = dataclasses.replace(result, settings={**settings, "starts": starts})
    if risk.has_tail and result.status is not Status.INTERRUPTED:
        designs = {"initial": x0, "optimized": np.asarray(problem.flatten(result.design))}
        result = dataclasses.replace(
            result, held_out=held_out_figures(problem, risk, key, samples, chunk_size, designs)
        )
    return result
