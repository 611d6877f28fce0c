"""Batched simulation and the variance-regularized objective, with AD and FD gradients."""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from assay._types import Design, Exogenous

if TYPE_CHECKING:
    from assay.problem import DesignProblem

__all__ = ["objective_terms"]


def objective_terms(
    problem: DesignProblem,
    design: Design,
    phis: Exogenous,
    variance_weight: float,
    chunk_size: int | None = None,
) -> tuple[jax.Array, tuple[jax.Array, jax.Array, jax.Array]]:
    """The objective with what it is made of: `(objective, (mean, variance, costs))`.

    objective = mean_i J_i + variance_weight * sum_i (J_i - mean)^2 / (N - 1), the paper's eq. 2.
    """
    costs = problem.evaluate(design, phis, "cost", chunk_size)
    mean = jnp.mean(costs)
    if costs.shape[0] > 1:
        variance = jnp.sum((costs - mean) ** 2) / (costs.shape[0] - 1)
    else:
        variance = jnp.zeros_like(mean)
    return mean + variance_weight * variance, (mean, variance, costs)
