"""Batched simulation and the risk the optimizer minimizes, with AD and FD gradients."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from assay._types import Design, Exogenous, Scalar, Vector
from assay.problem import DesignProblem, variance_regularized
from assay.risk import Risk

__all__ = ["ObjectiveTerms", "objective_terms"]


class ObjectiveTerms(NamedTuple):
    """What an objective evaluation is made of, beside its value (a pytree: it leaves `jit`).

    Attributes:
        mean: the mean cost of the batch.
        variance: the unbiased variance of the cost (0 for one run).
        terms: each term of the risk unweighted, in the order of `Risk.terms`.
        values: the per-run values of every metric the objective read, the cost included.
    """

    mean: Scalar
    variance: Scalar
    terms: Vector
    values: dict[str, Vector]


def objective_terms(
    problem: DesignProblem,
    design: Design,
    phis: Exogenous,
    risk: Risk,
    chunk_size: int | None = None,
) -> tuple[Scalar, ObjectiveTerms]:
    """The risk of the batch with what it is made of: `(objective, ObjectiveTerms)`.

    Each run is simulated once for all the metrics the risk reads and the cost, whose mean and
    variance every evaluation reports whatever the risk (`assay.problem.variance_regularized`).

    Example:
        >>> from assay.risk import cvar, mean
        >>> phis = toy_problem.sample_exogenous(jax.random.key(0), 100)
        >>> value, parts = objective_terms(
        ...     toy_problem, jnp.array([1.0]), phis, mean() + cvar(0.9)
        ... )
        >>> parts.terms.shape, bool(value > parts.mean)
        ((2,), True)
    """
    names = tuple(sorted({"cost", *risk.metrics}))
    values = problem.evaluate_metrics(design, phis, names, chunk_size)
    value, parts = risk.evaluate(values)
    _, (mean, variance) = variance_regularized(values["cost"], 0.0)
    terms = jnp.stack([jnp.asarray(parts[str(term)]) for _, term in risk.terms])
    return value, ObjectiveTerms(mean, variance, terms, values)


GRADIENTS = ("ad", "fd")


def finite_difference_steps(flat: jax.Array) -> jax.Array:
    """Central-difference steps: h_i = eps^(1/3) * max(1, |theta_i|).

    eps is the machine epsilon of the design's dtype, so the truncation error O(h^2) and the
    rounding error O(eps / h) of a central difference balance (about 6e-6 relative in float64,
    5e-3 in float32).
    """
    eps = jnp.finfo(flat.dtype).eps
    return eps ** (1.0 / 3.0) * jnp.maximum(1.0, jnp.abs(flat))


def make_value_and_grad(
    problem: DesignProblem,
    risk: Risk,
    gradient: str = "ad",
    chunk_size: int | None = None,
):
    """A function `(flat_design, phis) -> (objective, gradient, ObjectiveTerms)` for `risk`.

    `gradient="ad"` differentiates the objective exactly with `jax.value_and_grad`;
    `gradient="fd"` takes central (3-point) finite differences of the same objective with the
    steps of `finite_difference_steps`, evaluating the 2n perturbed designs with `jax.lax.map`.
    Both return the aux terms at the unperturbed design. The function is not jitted: callers
    compile it once for their batch shape.
    """
    if gradient not in GRADIENTS:
        raise ValueError(f"gradient must be one of {GRADIENTS}, got {gradient!r}")

    def terms(flat: jax.Array, phis: Exogenous):
        return objective_terms(problem, problem.unflatten(flat), phis, risk, chunk_size)

    if gradient == "ad":

        def ad(flat: jax.Array, phis: Exogenous):
            (value, aux), grad = jax.value_and_grad(terms, has_aux=True)(flat, phis)
            return value, grad, aux

        return ad

    def fd(flat: jax.Array, phis: Exogenous):
        value, aux = terms(flat, phis)
        steps = finite_difference_steps(flat)
        offsets = jnp.diag(steps)
        points = jnp.concatenate([flat[None, :] + offsets, flat[None, :] - offsets])
        values = jax.lax.map(lambda point: terms(point, phis)[0], points)
        n = flat.shape[0]
        spans = jnp.diagonal(points[:n]) - jnp.diagonal(points[n:])
        grad = (values[:n] - values[n:]) / spans
        return value, grad, aux

    return fd
