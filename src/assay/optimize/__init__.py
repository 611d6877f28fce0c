"""Variance-regularized robust design optimization (paper Sec. IV), one entry function."""

from __future__ import annotations

import logging
import math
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
from assay.objective import GRADIENTS, make_value_and_grad
from assay.optimize.adam import Adam
from assay.optimize.choice import CONSTRAINED_METHODS, METHODS, UNSET, Unset, choose_method
from assay.optimize.evaluator import Evaluator, NonFiniteObjectiveError
from assay.optimize.lbfgsb import LBFGSB
from assay.optimize.method import Method, Minimization
from assay.optimize.result import IterationRecord, OptimizeResult, Outcome, Status
from assay.optimize.slsqp import SLSQP
from assay.optimize.trust_constr import TrustConstr
from assay.problem import DesignProblem, check_key

__all__ = [
    "CONSTRAINED_METHODS",
    "LBFGSB",
    "METHODS",
    "SLSQP",
    "Adam",
    "IterationRecord",
    "Method",
    "Minimization",
    "NonFiniteObjectiveError",
    "OptimizeResult",
    "Outcome",
    "Status",
    "TrustConstr",
    "optimize",
]

logger = logging.getLogger(__name__)

_RECORDED_OPTIONS: dict[str, Any] = {
    "resample": False,
    "learning_rate": None,
    "tolerance": None,
    "scale": None,
}
"""The method options every run records in `settings` (and so in its checkpoint and
`optimize.json`), with these values where the method does not take them."""


def optimize(
    problem: DesignProblem,
    *,
    key: Key,
    samples: int = 512,
    variance_weight: float = 0.1,
    method: str | Method = "L-BFGS-B",
    gradient: str = "ad",
    max_iterations: int = 100,
    tolerance: float | Unset | None = UNSET,
    learning_rate: float | Unset = UNSET,
    resample: bool | Unset = UNSET,
    chunk_size: int | None = None,
    scale: str | Unset | None = UNSET,
    checkpoint: str | Path | None = None,
    callback: Callable[[IterationRecord], bool | None] | None = None,
) -> OptimizeResult:
    """Minimize mean cost + `variance_weight` * variance of the cost over the design.

    The sample set of exogenous parameters is drawn once from `key` and held fixed for the whole
    run (common random numbers: a sample-average approximation), so the objective the optimizer
    sees is deterministic and a quasi-Newton method can trust its line searches. With
    `method=Adam(resample=True)`, step k draws a fresh set from `fold_in(key, k)` instead.

    Args:
        problem: the design problem.
        key: the random key the sample set is drawn from (`jax.random.key(seed)`).
        samples: the number N of exogenous draws in the sample set.
        variance_weight: λ >= 0, the weight of the unbiased variance.
        method: the method with its options: `LBFGSB(...)` (box bounds), `SLSQP(...)` or
            `TrustConstr(...)` (box bounds and `problem.constraints`), or `Adam(...)` (Optax,
            box bounds by projection); or its name ("L-BFGS-B", "SLSQP", "trust-constr",
            "adam") for that method with its default options.
        gradient: "ad" for exact gradients by automatic differentiation, "fd" for central finite
            differences of the same objective (the paper's ablation).
        max_iterations: the most iterations (Adam: steps) to take.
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
        callback: called with an `IterationRecord` after every iteration; returning True stops.

    Returns:
        An `OptimizeResult`. Ctrl-C returns the best design so far with
        `Status.INTERRUPTED` (and the checkpoint saved).

    Raises:
        ValueError: for bad arguments, and `NonFiniteObjectiveError` (a ValueError) when the
            cost or gradient is NaN or infinite, naming the iteration, design and samples.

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
    _check_arguments(problem, samples, variance_weight, gradient, max_iterations)
    method = choose_method(
        method, tolerance=tolerance, learning_rate=learning_rate, resample=resample, scale=scale
    )
    if problem.constraints is not None and not method.constrained:
        raise ValueError(
            f"method {method.name!r} cannot honour problem.constraints; use one of "
            f"{list(CONSTRAINED_METHODS)}, or remove the constraints"
        )
    key = check_key(key)
    x0 = np.asarray(problem.flatten(problem.design), dtype=np.float64)
    lower, upper = problem.flat_bounds()
    fixed = problem.sample_exogenous(key, samples)
    _check_cost_is_scalar(problem, fixed)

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
        "variance_weight": float(variance_weight),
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
    function = make_value_and_grad(problem, variance_weight, gradient, chunk_size)
    evaluator = Evaluator(
        function,
        phis_for_step,
        np.asarray(problem.flatten(problem.design)),
        {k: v for k, v in settings.items() if k != "max_iterations"},
        checkpoint,
        _per_sample_gradients(problem),
        problem.entry_names,
        fingerprint=problem_fingerprint(problem),
    )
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
        )
        history.append(record)
        evaluator.iteration = len(history)
        evaluator.save()
        logger.info(
            "iteration %d: objective %.6g (mean %.6g, variance %.6g), |gradient| %.3g, %.1f s",
            record.iteration,
            record.objective,
            record.mean,
            record.variance,
            record.gradient_norm,
            record.elapsed,
        )
        return bool(callback(record)) if callback is not None else False

    constraints = _constraint_functions(problem) if method.constrained else None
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
        design=problem.unflatten(
            jnp.asarray(x.astype(np.asarray(problem.flatten(problem.design)).dtype))
        ),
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
        settings=settings,
    )


def _check_arguments(
    problem: DesignProblem,
    samples: int,
    variance_weight: float,
    gradient: str,
    max_iterations: int,
) -> None:
    if not isinstance(problem, DesignProblem):
        raise ValueError(f"problem must be an assay.DesignProblem, got {type(problem).__name__}")
    if gradient not in GRADIENTS:
        raise ValueError(f"gradient must be one of {list(GRADIENTS)}, got {gradient!r}")
    if not isinstance(samples, int | np.integer) or samples < 1:
        raise ValueError(f"samples must be a positive integer, got {samples!r}")
    if not math.isfinite(variance_weight) or variance_weight < 0:
        raise ValueError(f"variance_weight must be a finite number >= 0, got {variance_weight!r}")
    if variance_weight > 0 and samples < 2:
        raise ValueError(
            f"a variance weight of {variance_weight} needs samples >= 2 to estimate a variance, "
            f"got samples={samples}"
        )
    if not isinstance(max_iterations, int | np.integer) or max_iterations < 1:
        raise ValueError(f"max_iterations must be a positive integer, got {max_iterations!r}")


def _check_cost_is_scalar(problem: DesignProblem, phis: Any) -> None:
    phi = jax.tree_util.tree_map(lambda leaf: leaf[0], phis)
    try:
        shape = jax.eval_shape(lambda: problem.cost(problem.simulate(problem.design, phi))).shape
    except Exception as error:
        raise ValueError(
            f"simulating the initial design failed: {type(error).__name__}: {error}"
        ) from error
    if shape != ():
        raise ValueError(f"cost must return a scalar, got an array of shape {shape}")


def _per_sample_gradients(problem: DesignProblem) -> Callable[..., Any]:
    def one(flat: jax.Array, phi: Any) -> jax.Array:
        return problem.cost(problem.simulate(problem.unflatten(flat), phi))

    per_sample = jax.vmap(jax.grad(one), in_axes=(None, 0))
    return jax.jit(per_sample)


def _constraint_functions(problem: DesignProblem):
    if problem.constraints is None:
        return None
    constraint = problem.constraints

    def value(flat: jax.Array) -> jax.Array:
        return jnp.atleast_1d(constraint(problem.unflatten(flat)))

    shape = jax.eval_shape(value, problem.flatten(problem.design)).shape
    if len(shape) != 1:
        raise ValueError(f"constraints must return a vector, got an array of shape {shape}")
    compiled_value = jax.jit(value)
    compiled_jacobian = jax.jit(jax.jacrev(value))
    dtype = np.asarray(problem.flatten(problem.design)).dtype

    def numpy_value(x: np.ndarray) -> np.ndarray:
        return np.asarray(compiled_value(jnp.asarray(x.astype(dtype))), dtype=np.float64)

    def numpy_jacobian(x: np.ndarray) -> np.ndarray:
        return np.asarray(compiled_jacobian(jnp.asarray(x.astype(dtype))), dtype=np.float64)

    return numpy_value, numpy_jacobian
