"""The problem's functions besides the objective that an optimization compiles: each run's
gradient (to say which runs make a gradient non-finite) and the constraints with their Jacobian
as NumPy functions for the SciPy methods."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from assay.problem import DesignProblem
from assay.risk import Risk


def per_sample_gradients(problem: DesignProblem, risk: Risk) -> Callable[..., Any]:
    """Each run's gradient of the sum of the metrics the objective reads (to say which runs
    make a gradient non-finite), compiled: `(flat design, phis) -> (N, size)`.

    Example:
        >>> from assay.risk import mean
        >>> phis = toy_problem.sample_exogenous(jax.random.key(0), 3)
        >>> per_sample_gradients(toy_problem, mean())(jnp.array([1.0]), phis).shape
        (3, 1)
    """
    metrics = [problem.metric(name) for name in sorted({"cost", *risk.metrics})]

    def one(flat: jax.Array, phi: Any) -> jax.Array:
        trace = problem.simulate(problem.unflatten(flat), phi)
        return sum((metric(trace) for metric in metrics), start=jnp.zeros(()))

    per_sample = jax.vmap(jax.grad(one), in_axes=(None, 0))
    return jax.jit(per_sample)


def constraint_functions(
    problem: DesignProblem,
) -> tuple[Callable[[np.ndarray], np.ndarray], Callable[[np.ndarray], np.ndarray]] | None:
    """The constraints c(θ) >= 0 and their Jacobian as compiled functions of a float64 flat
    design that return float64 arrays; None for a problem without constraints.

    Example:
        >>> constrained = assay.DesignProblem(
        ...     jnp.array([1.0, 2.0]), exogenous={"a": dist.Normal(0.0, 1.0)},
        ...     simulate=lambda theta, phi: theta.sum() * phi["a"], cost=lambda trace: trace,
        ...     constraints=lambda theta: theta[0] - theta[1],
        ... )
        >>> value, jacobian = constraint_functions(constrained)
        >>> value(np.array([3.0, 1.0])), jacobian(np.array([3.0, 1.0]))
        (array([2.]), array([[ 1., -1.]]))
        >>> constraint_functions(toy_problem) is None
        True
    """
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
