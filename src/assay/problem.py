"""The design problem: design, exogenous parameters, simulator and cost (paper Sec. III)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Collection, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from jax.flatten_util import ravel_pytree

from assay._types import Constraints, Cost, Design, Exogenous, Key, Metrics, Simulator, Trace
from assay.objective import objective_terms

__all__ = ["DesignProblem", "independent_draws"]


def _leaf_bounds(bound: Any, design: Design, fill: float, name: str) -> list[np.ndarray]:
    """One float64 array per design leaf, `fill` where the user gave no bound."""
    design_leaves, design_def = jax.tree_util.tree_flatten(design)
    if bound is None:
        return [np.full(np.shape(leaf), fill) for leaf in design_leaves]
    bound_leaves, bound_def = jax.tree_util.tree_flatten(bound, is_leaf=lambda x: x is None)
    if bound_def != jax.tree_util.tree_structure(design, is_leaf=lambda x: x is None):  # type: ignore[operator]
        raise ValueError(
            f"{name} must have the same structure as the design: got {bound_def}, "
            f"expected {design_def} (use None for a leaf without a bound)"
        )
    result = []
    for leaf, value in zip(design_leaves, bound_leaves, strict=True):
        if value is None:
            result.append(np.full(np.shape(leaf), fill))
            continue
        value = np.asarray(value, dtype=np.float64)
        try:
            result.append(np.broadcast_to(value, np.shape(leaf)).copy())
        except ValueError:
            raise ValueError(
                f"{name} leaf of shape {value.shape} does not broadcast to the design leaf's "
                f"shape {np.shape(leaf)}"
            ) from None
        if np.isnan(result[-1]).any():
            raise ValueError(f"{name} contains NaN; use -inf/inf or None for no bound")
    return result


def independent_draws(
    exogenous: Mapping[str, dist.Distribution], key: Key, n: int, skip: Collection[str] = ()
) -> Exogenous:
    """`n` independent draws of every name, the i-th name in sorted order from `fold_in(key, i)`.

    This is how `DesignProblem.sample_exogenous` draws without a `sampler` (skipping the frozen
    names, which keeps the others' draws as they were); a sampler that makes some names
    dependent can start from it, so that the other names keep their draws.

    Example:
        >>> import numpyro.distributions as dist
        >>> independent_draws({"a": dist.Normal(0.0, 1.0)}, jax.random.key(0), 3)["a"].shape
        (3,)
    """
    draws = {}
    for index, name in enumerate(sorted(exogenous)):
        if name in skip:
            continue
        # numpyro broadcasts parameters against the sample shape by rank promotion; allow it
        # here so that strict user settings do not reject ordinary draws.
        with jax.numpy_rank_promotion("allow"):
            draws[name] = exogenous[name].sample(jax.random.fold_in(key, index), (n,))
    return draws


def _check_design(design: Design) -> None:
    leaves = jax.tree_util.tree_leaves(design)
    if not leaves:
        raise ValueError("the design is empty: give a pytree with at least one float array")
    for leaf in leaves:
        array = np.asarray(leaf)
        if not np.issubdtype(array.dtype, np.floating):
            raise ValueError(
                f"every design leaf must be a float array, got dtype {array.dtype}; "
                "write integers as floats (1.0, not 1)"
            )
        if not np.all(np.isfinite(array)):
            raise ValueError(f"the initial design has non-finite entries: {array}")


@dataclasses.dataclass(frozen=True, eq=False)
class DesignProblem:
    """A robust design problem: minimize E[J(S(θ, φ))] + λ Var[J(S(θ, φ))] over θ.

    Args:
        design: the initial design θ0, any pytree of float arrays.
        exogenous: names mapped to `numpyro.distributions.Distribution`s; φ is drawn from them
            independently and handed to `simulate` as a dict with the same names.
        simulate: a pure, deterministic JAX function `simulate(theta, phi) -> trace`.
        cost: `cost(trace) -> scalar` to minimize.
        lower: lower box bounds, a pytree shaped like `design` (`None` for no bound, for the
            whole design or for one leaf).
        upper: upper box bounds, as `lower`.
        constraints: `c(theta) -> vector`; a design is feasible when every entry is `>= 0`.
        metrics: further scalar functions of the trace to certify; `cost` is always one.
        frozen: exogenous names fixed at given values (see `freeze`).
        name: a label used in reports.
        sampler: `sampler(key, n) -> phis`, drawing `n` sets of every exogenous name jointly,
            for parameters that are not independent (e.g. several names sharing one random
            variate). Each name's distribution still gives its shape and its marginal law.
            `None` (the default) draws every name independently from its distribution.

    Example:
        >>> import jax.numpy as jnp, numpyro.distributions as dist
        >>> problem = DesignProblem(
        ...     jnp.array([0.0]),
        ...     exogenous={"phi": dist.Normal(1.0, 0.5)},
        ...     simulate=lambda theta, phi: theta[0] - phi["phi"],
        ...     cost=lambda trace: trace**2,
        ... )
        >>> problem.sample_exogenous(jax.random.key(0), 4)["phi"].shape
        (4,)
    """

    design: Design
    exogenous: Mapping[str, dist.Distribution]
    simulate: Simulator
    cost: Cost
    lower: Any = None
    upper: Any = None
    constraints: Constraints | None = None
    metrics: Metrics | None = None
    frozen: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    name: str = "problem"
    sampler: Callable[[Key, int], Exogenous] | None = None
    _compiled_draws: Callable[[Key, int], Exogenous] = dataclasses.field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        # Called outside a trace, drawing op by op compiled every operation of every
        # distribution: 1.4 s for 20 AGV draws, against one compilation of the whole draw.
        object.__setattr__(self, "_compiled_draws", jax.jit(self._draws, static_argnums=1))
        _check_design(self.design)
        if not isinstance(self.exogenous, Mapping) or not self.exogenous:
            raise ValueError(
                "exogenous must be a non-empty mapping from names to numpyro distributions, "
                f"got {self.exogenous!r}"
            )
        for name, distribution in self.exogenous.items():
            if not isinstance(distribution, dist.Distribution):
                raise ValueError(
                    f"exogenous[{name!r}] must be a numpyro.distributions.Distribution, "
                    f"got {type(distribution).__name__}"
                )
        for label, function in [("simulate", self.simulate), ("cost", self.cost)]:
            if not callable(function):
                raise ValueError(f"{label} must be a function, got {type(function).__name__}")
        if self.sampler is not None and not callable(self.sampler):
            raise ValueError(
                f"sampler must be a function (key, n) -> phis or None, got {self.sampler!r}"
            )
        if self.constraints is not None and not callable(self.constraints):
            raise ValueError("constraints must be a function theta -> vector or None")
        for metric, function in (self.metrics or {}).items():
            if not callable(function):
                raise ValueError(f"metrics[{metric!r}] must be a function of the trace")
        unknown = set(self.frozen) - set(self.exogenous)
        if unknown:
            raise ValueError(
                f"cannot freeze {sorted(unknown)}: not exogenous names; "
                f"known names are {sorted(self.exogenous)}"
            )
        lower, upper = self.flat_bounds()
        if np.any(lower > upper):
            where = np.flatnonzero(lower > upper)
            raise ValueError(
                f"lower bound above upper bound at flat design indices {where.tolist()}: "
                f"lower {lower[where].tolist()}, upper {upper[where].tolist()}"
            )
        flat = np.asarray(self.flatten(self.design), dtype=np.float64)
        outside = np.flatnonzero((flat < lower) | (flat > upper))
        if outside.size:
            raise ValueError(
                f"the initial design is outside its bounds at flat indices {outside.tolist()}: "
                f"values {flat[outside].tolist()}, lower {lower[outside].tolist()}, "
                f"upper {upper[outside].tolist()}"
            )

    # --- the design as a flat vector -----------------------------------------------------------

    def flatten(self, design: Design) -> jax.Array:
        """The design as one flat vector, in the order `unflatten` expects."""
        return ravel_pytree(design)[0]

    def unflatten(self, flat: Any) -> Design:
        """A flat vector back to a design with the structure (and dtypes) of `self.design`."""
        flat = jnp.asarray(flat)
        size = self.flatten(self.design).size
        if flat.shape != (size,):
            raise ValueError(f"a flat design of this problem has shape ({size},), got {flat.shape}")
        return ravel_pytree(self.design)[1](flat)

    @property
    def size(self) -> int:
        """The number of scalar design parameters."""
        return int(self.flatten(self.design).size)

    def flat_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds as flat float64 vectors (`-inf`/`inf` where unbounded)."""
        lower = _leaf_bounds(self.lower, self.design, -np.inf, "lower")
        upper = _leaf_bounds(self.upper, self.design, np.inf, "upper")
        return (
            np.concatenate([x.ravel() for x in lower]),
            np.concatenate([x.ravel() for x in upper]),
        )

    @property
    def has_bounds(self) -> bool:
        """Whether any design parameter has a finite bound."""
        lower, upper = self.flat_bounds()
        return bool(np.isfinite(lower).any() or np.isfinite(upper).any())

    # --- the exogenous parameters --------------------------------------------------------------

    @property
    def metric_functions(self) -> dict[str, Cost]:
        """Every certifiable metric by name, `cost` included."""
        return {"cost": self.cost, **dict(self.metrics or {})}

    def metric(self, name: str) -> Cost:
        """The function of the trace called `name`, with a clear error for an unknown name."""
        functions = self.metric_functions
        if name not in functions:
            raise ValueError(f"unknown metric {name!r}; this problem has {sorted(functions)}")
        return functions[name]

    def sample_exogenous(self, key: Key, n: int) -> Exogenous:
        """Draw `n` independent exogenous parameter sets.

        Without a `sampler`, each name draws from its own key (`fold_in(key, i)` for the i-th
        name in sorted order), so adding a name to a problem does not change the draws of the
        others. With one, `sampler(key, n)` draws them all. Frozen names are broadcast to the
        batch in either case.

        Returns:
            A dict from each exogenous name to an array with a leading batch axis of length `n`.
        """
        if isinstance(n, bool) or int(n) != n or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        return self._compiled_draws(key, int(n))

    def _draws(self, key: Key, n: int) -> Exogenous:
        """`sample_exogenous` itself, compiled once per `n` by `__post_init__`."""
        if self.sampler is None:
            phis = independent_draws(self.exogenous, key, n, skip=set(self.frozen))
        else:
            phis = self._joint_draws(self.sampler, key, n)
        for name, value in self.frozen.items():
            distribution = self.exogenous[name]
            shape = (n, *distribution.batch_shape, *distribution.event_shape)
            value = jnp.asarray(value, dtype=jnp.result_type(float))
            phis[name] = jnp.broadcast_to(value, shape)
        return {name: phis[name] for name in sorted(self.exogenous)}

    def _joint_draws(self, sampler: Callable[[Key, int], Exogenous], key: Key, n: int) -> Exogenous:
        """`sampler(key, n)`, checked to give every name with its distribution's shape."""
        with jax.numpy_rank_promotion("allow"):
            drawn = sampler(key, n)
        if not isinstance(drawn, Mapping) or set(drawn) != set(self.exogenous):
            names = sorted(drawn) if isinstance(drawn, Mapping) else type(drawn).__name__
            raise ValueError(
                f"sampler must return a dict with every exogenous name {sorted(self.exogenous)}, "
                f"got {names}"
            )
        for name, distribution in self.exogenous.items():
            shape = (n, *distribution.batch_shape, *distribution.event_shape)
            if jnp.shape(drawn[name]) != shape:
                raise ValueError(
                    f"sampler returned {name!r} with shape {jnp.shape(drawn[name])}, expected "
                    f"{shape} (n, then the distribution's batch and event shape)"
                )
        return dict(drawn)

    def freeze(self, **values: Any) -> DesignProblem:
        """A new problem whose named exogenous parameters are fixed at the given values.

        Example:
            >>> toy_problem.freeze(b=0.5).sample_exogenous(jax.random.key(0), 2)["b"]
            Array([0.5, 0.5], dtype=float64)
        """
        for name, value in values.items():
            if name not in self.exogenous:
                raise ValueError(
                    f"cannot freeze {name!r}: not an exogenous name; known names are "
                    f"{sorted(self.exogenous)}"
                )
            distribution = self.exogenous[name]
            expected = (*distribution.batch_shape, *distribution.event_shape)
            if np.broadcast_shapes(np.shape(value), expected) != expected:
                raise ValueError(
                    f"value for {name!r} has shape {np.shape(value)}, expected one that "
                    f"broadcasts to {expected}"
                )
        return dataclasses.replace(self, frozen={**self.frozen, **values})

    @property
    def varying(self) -> list[str]:
        """Exogenous names that are drawn at random (not frozen), sorted."""
        return sorted(set(self.exogenous) - set(self.frozen))

    # --- evaluation -----------------------------------------------------------------------------

    def trace(self, design: Design, phi: Exogenous) -> Trace:
        """The simulator's trace for one design and one exogenous draw."""
        return self.simulate(design, phi)

    def evaluate(
        self,
        design: Design,
        phis: Exogenous,
        metric: str = "cost",
        chunk_size: int | None = None,
    ) -> jax.Array:
        """The metric of every simulation in a batch: `metric(simulate(design, phi_i))`.

        Args:
            design: the design to simulate.
            phis: a batch of exogenous draws, as from `sample_exogenous`.
            metric: which function of the trace (`"cost"` or a name in `metrics`).
            chunk_size: evaluate this many simulations at a time (`jax.lax.map` over chunks of a
                `vmap`), bounding memory for large batches; `None` vectorizes the whole batch.

        Returns:
            A vector with one value per simulation.
        """
        function = self.metric(metric)

        def one(pair: tuple[Design, Exogenous]) -> jax.Array:
            value = jnp.asarray(function(self.simulate(*pair)))
            if value.shape != ():
                raise ValueError(
                    f"metric {metric!r} must return a scalar, got an array of shape {value.shape}"
                )
            return value

        # Each simulation gets its own copy of the design: when the batch is sharded over
        # devices, a shared design made the reverse pass reduce its gradient across devices at
        # every time step (DESIGN.md, measured 4x slower); copies reduce once, at the end.
        n = jax.tree_util.tree_leaves(phis)[0].shape[0]
        designs = jax.tree_util.tree_map(
            lambda leaf: jnp.broadcast_to(leaf, (n, *jnp.shape(leaf))), design
        )
        if chunk_size is None:
            return jax.vmap(one)((designs, phis))
        return jax.lax.map(one, (designs, phis), batch_size=int(chunk_size))

    def objective(
        self,
        design: Design,
        phis: Exogenous,
        variance_weight: float,
        chunk_size: int | None = None,
    ) -> jax.Array:
        """Mean cost plus `variance_weight` times its unbiased variance over the batch (eq. 2).

        Example:
            >>> phis = toy_problem.sample_exogenous(jax.random.key(0), 8)
            >>> costs = toy_problem.evaluate(jnp.array([1.0]), phis)
            >>> value = toy_problem.objective(jnp.array([1.0]), phis, 0.1)
            >>> bool(jnp.isclose(value, costs.mean() + 0.1 * costs.var(ddof=1)))
            True
        """
        return objective_terms(self, design, phis, variance_weight, chunk_size)[0]
