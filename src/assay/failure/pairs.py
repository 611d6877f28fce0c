"""Pairs of runs as one run: the problem whose failures are the steep pairs of a sensitivity study.

A sensitivity certificate bounds the slope |J(φ1) - J(φ2)| / ||φ1 - φ2|| over pairs of draws of
the varied names, the others held at their nominal values (`assay.sensitivity`). `pair_problem`
makes that a problem of its own: its exogenous names are each varied name twice, `NAME/1` and
`NAME/2`, with the name's law (so its prior is the pair's, the two draws independent), the
nominal names frozen, and its metric `"slope"` the pair's slope. Any failure-mode search then
searches over pairs: `falsify(pair_problem(...), design, metric="slope", threshold=L)` looks
for pairs steeper than L, as `assay.challenge` does against a sensitivity certificate's end
point.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp

from assay._types import Design, Exogenous
from assay.certify.planning import resolve_vary
from assay.problem import DesignProblem

__all__ = ["SLOPE", "pair_names", "pair_problem"]

SLOPE = "slope"
"""The pair problem's metric: the pair's slope."""


def pair_names(name: str) -> tuple[str, str]:
    """The two exogenous names of a varied name in the pair problem.

    Example:
        >>> pair_names("friction")
        ('friction/1', 'friction/2')
    """
    return f"{name}/1", f"{name}/2"


def pair_problem(
    problem: DesignProblem,
    metric: str,
    vary: Sequence[str] | None,
    nominal: Mapping[str, Any] | None = None,
) -> DesignProblem:
    """The problem whose runs are pairs of runs of `problem`, and whose metric is their slope.

    Args:
        problem: the design problem.
        metric: the J of the slope: `"cost"` or a name in `problem.metrics`.
        vary: the varied names (None: every name `problem` does not freeze), as in
            `assay.sensitivity`.
        nominal: the values of the names that are neither varied nor frozen.

    Returns:
        A `DesignProblem` with the same design, bounds and names of the design's entries;
        exogenous names `NAME/1` and `NAME/2` for each varied name, the others frozen; the
        pair's slope as its cost and as its metric `"slope"`.

    Raises:
        ValueError: as `assay.sensitivity` for `vary` and `nominal`; an unknown metric; a
            problem with a joint `sampler` (a pair's draws need each name's own law).

    Example:
        >>> pairs = pair_problem(toy_problem, "cost", ["a"], {"b": 0.5})
        >>> sorted(pairs.exogenous), sorted(pairs.frozen)
        (['a/1', 'a/2', 'b'], ['b'])
        >>> phi = {"a/1": jnp.array(0.0), "a/2": jnp.array(2.0), "b": jnp.array(0.5)}
        >>> float(pairs.evaluate(toy_problem.design, jax.tree.map(lambda x: x[None], phi),
        ...                      "slope")[0])  # the cost is a + b: slope 1
        1.0
    """
    function = problem.metric(metric)
    if problem.sampler is not None:
        raise ValueError(
            "the problem draws its exogenous names jointly (a sampler), so a pair of draws "
            "has no law of its own per name; a search over pairs needs independent names"
        )
    names, held = resolve_vary(problem, vary, nominal)
    fixed = problem.freeze(**held) if held else problem
    others = [name for name in fixed.exogenous if name not in names]
    exogenous = {name: fixed.exogenous[name] for name in others}
    for name in names:
        for twin in pair_names(name):
            if twin in fixed.exogenous:
                raise ValueError(
                    f"the pair problem names the two draws of {name!r} {pair_names(name)}, "
                    f"but {twin!r} is already an exogenous name; rename it"
                )
            exogenous[twin] = fixed.exogenous[name]

    def halves(phi: Exogenous) -> tuple[Exogenous, Exogenous]:
        shared = {name: phi[name] for name in others}
        first = {**shared, **{name: phi[pair_names(name)[0]] for name in names}}
        second = {**shared, **{name: phi[pair_names(name)[1]] for name in names}}
        return first, second

    def simulate(design: Design, phi: Exogenous) -> dict[str, Any]:
        first, second = halves(phi)
        flat = [jnp.ravel(first[name]) - jnp.ravel(second[name]) for name in names]
        return {
            "first": fixed.simulate(design, first),
            "second": fixed.simulate(design, second),
            "distance": jnp.linalg.norm(jnp.concatenate(flat)),
        }

    def slope(trace: dict[str, Any]) -> jax.Array:
        change = jnp.asarray(function(trace["first"])) - jnp.asarray(function(trace["second"]))
        return jnp.abs(change) / trace["distance"]

    return DesignProblem(
        problem.design,
        exogenous=exogenous,
        simulate=simulate,
        cost=slope,
        lower=problem.lower,
        upper=problem.upper,
        metrics={SLOPE: slope},
        frozen=dict(fixed.frozen),
        name=f"{problem.name} (pairs of runs)",
        design_names=problem.design_names,
    )
