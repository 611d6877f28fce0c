"""The held-out sample set: a risk with a tail measured on draws the optimizer never saw.

A risk with a CVaR term is fitted to the tail of the optimization's sample set, where a few runs
decide it; `assay.optimize` evaluates the initial and the optimized design on `samples` fresh
draws from `fold_in(key, HELD_OUT_FOLD)` too (`OptimizeResult.held_out`), so that a tail fitted
to the sample set shows (docs/risk.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from assay._sharding import shard_batch
from assay._types import Key
from assay.objective import objective_terms
from assay.problem import DesignProblem
from assay.risk import Risk

HELD_OUT_FOLD = 2**32 - 1
"""What the held-out sample set folds into the optimization's key (`fold_in(key, HELD_OUT_FOLD)`).
Adam's resampling folds in its step numbers, which stay far below it."""


def held_out_figures(
    problem: DesignProblem,
    risk: Risk,
    key: Key,
    samples: int,
    chunk_size: int | None,
    designs: dict[str, np.ndarray],
) -> dict[str, dict[str, float]]:
    """The objective and each risk term at each design, by label, on the held-out sample set:
    `samples` fresh draws from `fold_in(key, HELD_OUT_FOLD)` (what `OptimizeResult.held_out`
    holds for the initial and the optimized design).

    Example:
        >>> from assay.risk import cvar, mean
        >>> figures = held_out_figures(
        ...     toy_problem, mean() + cvar(0.9), jax.random.key(0), 100, None, {"given": [1.0]}
        ... )
        >>> sorted(figures["given"])
        ['cvar(0.9)', 'mean', 'objective']
    """
    phis = shard_batch(problem.sample_exogenous(jax.random.fold_in(key, HELD_OUT_FOLD), samples))
    dtype = np.asarray(problem.flatten(problem.design)).dtype
    term_names = [str(term) for _, term in risk.terms]

    @jax.jit
    def evaluate(flat: jax.Array) -> tuple[jax.Array, jax.Array]:
        value, parts = objective_terms(problem, problem.unflatten(flat), phis, risk, chunk_size)
        return value, parts.terms

    held_out = {}
    for label, flat in designs.items():
        value, terms = evaluate(jnp.asarray(np.asarray(flat).astype(dtype)))
        held_out[label] = {
            "objective": float(value),
            **{name: float(term) for name, term in zip(term_names, np.asarray(terms), strict=True)},
        }
    return held_out
