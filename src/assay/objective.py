"""Batched simulation and the variance-regularized objective, with AD and FD gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from assay._types import Design, Exogenous
from assay.problem import DesignProblem, variance_regularized

__all__ = ["objective_terms"]


def objective_terms(
    problem: DesignProblem,
    design: Design,
    phis: Exogenous,
    variance_weight: float,
    chunk_size: int | None = None,
) -> tuple[jax.Array, tuple[jax.Array, jax.Array, jax.Array]]:
    """The objective with what it is made of: `(objective, (mean, variance, costs))`.

    The costs of the batch, regularized by `assay.problem.variance_regularized` (eq. 2).
    """
    costs = problem.evaluate(design, phis, "cost", chunk_size)
    value, (mean, variance) = variance_regularized(costs, variance_weight)
    return value, (mean, variance, costs)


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
    variance_weight: float,
    gradient: str = "ad",
    chunk_size: int | None = None,
):
    """A function `(flat_design, phis) -> (objective, gradient, (mean, variance, costs))`.

    `gradient="ad"` differentiates the objective exactly with `jax.value_and_grad`;
    `gradient="fd"` takes central (3-point) finite differences of the same objective with the
    steps of `finite_difference_steps`, evaluating the 2n perturbed designs with `jax.lax.map`.
    Both return the aux terms at the unperturbed design. The function is not jitted: callers
    compile it once for their batch shape.
    """
    if gradient not in GRADIENTS:
        raise ValueError(f"gradient must be one of {GRADIENTS}, got {gradient!r}")

    def terms(flat: jax.Array, phis: Exogenous):
        return objective_terms(problem, problem.unflatten(flat), phis, variance_weight, chunk_size)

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
