"""The design problem: design, exogenous parameters, simulator and cost (paper Sec. III).

`DesignProblem` and the checks it makes when it is built live here. The helpers it uses are
re-exported from their modules: `check_key`, `independent_draws` and `variance_regularized`
(`assay._batch`), `format_entries`, `format_draw` and `path_name` (`assay._design_text`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from jax.flatten_util import ravel_pytree

from assay._batch import check_key, independent_draws, variance_regularized
from assay._design_text import bound_rows, format_draw, format_entries, path_name
from assay._design_tree import check_design, leaf_bounds
from assay._types import Constraints, Cost, Design, Exogenous, Key, Metrics, Simulator, Trace

__all__ = [
    "DesignProblem",
    "check_key",
    "format_draw",
    "format_entries",
    "independent_draws",
    "path_name",
    "variance_regularized",
]


@dataclasses.dataclass(frozen=True, eq=False)
class DesignProblem:
    """A robust design problem: minimize E[J(S(θ, φ))] + λ Var[J(S(θ, φ))] over θ.

    Args:
        design: the initial design θ0, any pytree of float arrays. A vector is one array
            (`jnp.array([1.0, 2.0])`); a Python list of numbers is refused, since its entries
            would reach `simulate` as a list of scalars (a list of arrays is a valid pytree).
        exogenous: names mapped to `numpyro.distributions.Distribution`s; φ is drawn from them
            independently and handed to `simulate` as a dict with the same names.
        simulate: a pure, deterministic JAX function `simulate(theta, phi) -> trace`.
        cost: `cost(trace) -> scalar` to minimize.
        lower: lower box bounds: `None` (no bound), one number (the bound of every entry:
            `lower=0.0`), or a pytree with the structure of `design` holding, for each leaf,
            `None` (no bound) or a value that broadcasts to the leaf's shape.
        upper: upper box bounds, as `lower`.
        constraints: `c(theta) -> vector`; a design is feasible when every entry is `>= 0`.
        metrics: further scalar functions of the trace to certify; `cost` is always one.
        frozen: exogenous names fixed at given values (see `freeze`).
        name: a label used in reports.
        sampler: `sampler(key, n) -> phis`, drawing `n` sets of every exogenous name jointly,
            for parameters that are not independent (e.g. several names sharing one random
            variate). Each name's distribution still gives its shape and its marginal law.
            `None` (the default) draws every name independently from its distribution.
        design_names: a name for each scalar design entry, in flat order, for messages and
            reports (a design given as one array has no names of its own); `None` names each
            entry by its path in the design pytree (see `entry_names`).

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
    design_names: tuple[str, ...] | None = None
    _compiled_draws: Callable[[Key, int], Exogenous] = dataclasses.field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        # Called outside a trace, drawing op by op compiled every operation of every
        # distribution: 1.4 s for 20 AGV draws, against one compilation of the whole draw.
        object.__setattr__(self, "_compiled_draws", jax.jit(self._draws, static_argnums=1))
        check_design(self.design)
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
        if self.design_names is not None:
            names = tuple(self.design_names)
            if len(names) != self.size or not all(isinstance(n, str) and n for n in names):
                raise ValueError(
                    f"design_names must be {self.size} non-empty strings, one per scalar design "
                    f"entry in flat order, got {list(names)!r}"
                )
            if len(set(names)) != len(names):
                raise ValueError(f"design_names must be distinct, got {list(names)!r}")
            object.__setattr__(self, "design_names", names)
        names = self.entry_names
        flat = np.asarray(self.flatten(self.design), dtype=np.float64)
        bad = np.flatnonzero(~np.isfinite(flat))
        if bad.size:
            raise ValueError(
                "the initial design has non-finite entries: "
                f"{format_entries([names[i] for i in bad], flat[bad])}"
            )
        lower, upper = self.flat_bounds()
        crossed = np.flatnonzero(lower > upper)
        if crossed.size:
            raise ValueError(
                "lower bound above upper bound for "
                + bound_rows(names, crossed, {"lower": lower, "upper": upper})
            )
        outside = np.flatnonzero((flat < lower) | (flat > upper))
        if outside.size:
            raise ValueError(
                "the initial design is outside its bounds at "
                + bound_rows(names, outside, {"value": flat, "lower": lower, "upper": upper})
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
            names = self.entry_names
            listed = ", ".join(names[:12]) + (", ..." if size > 12 else "")
            raise ValueError(
                f"a flat design of this problem has shape ({size},), one value per entry "
                f"({listed}), got shape {flat.shape}"
            )
        return ravel_pytree(self.design)[1](flat)

    @property
    def entry_names(self) -> tuple[str, ...]:
        """A name for each scalar design entry, in flat order: `design_names`, or its path.

        A path reads as Python indexing without the quotes: `gains[1]` for entry 1 of the
        array under the key `gains`, `planner.w[0,2]` for a nested dict's matrix entry, `kd`
        for a scalar leaf, `theta[3]` for a design that is one array.

        Example:
            >>> import jax.numpy as jnp, numpyro.distributions as dist
            >>> problem = DesignProblem(
            ...     {"gains": jnp.array([1.0, 2.0]), "kd": jnp.array(0.5)},
            ...     exogenous={"phi": dist.Normal(0.0, 1.0)},
            ...     simulate=lambda theta, phi: theta["kd"] * phi["phi"],
            ...     cost=lambda trace: trace**2,
            ... )
            >>> problem.entry_names
            ('gains[0]', 'gains[1]', 'kd')
        """
        if self.design_names is not None:
            return self.design_names
        names: list[str] = []
        for path, leaf in jax.tree_util.tree_flatten_with_path(self.design)[0]:
            base = path_name(path)
            if not base or base.startswith("["):
                base = "theta" + base  # the design itself is an array, or a list or tuple
            shape = np.shape(leaf)
            if not shape:
                names.append(base)
                continue
            for index in np.ndindex(*shape):
                names.append(f"{base}[{','.join(str(i) for i in index)}]")
        return tuple(names)

    @property
    def size(self) -> int:
        """The number of scalar design parameters."""
        return int(self.flatten(self.design).size)

    def flat_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds as flat float64 vectors (`-inf`/`inf` where unbounded)."""
        lower = leaf_bounds(self.lower, self.design, -np.inf, "lower")
        upper = leaf_bounds(self.upper, self.design, np.inf, "upper")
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
        return self._compiled_draws(check_key(key), int(n))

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

    def with_metrics(self, **metrics: Cost) -> DesignProblem:
        """A new problem with these metrics added (a metric of the same name is replaced).

        Each new metric is checked on one simulation of the initial design (shapes only, with
        `jax.eval_shape`: nothing is simulated): it must return a scalar, and an error it raises
        when it reads the trace (an STL requirement that names a signal the trace does not
        provide, say) is raised here, naming the metric, instead of at the first certificate.

        Raises:
            ValueError: a metric is called "cost" (the cost is always a metric, as `cost`), is
                not a function, or fails on the trace.

        Example:
            >>> peaked = toy_problem.with_metrics(magnitude=lambda trace: jnp.abs(trace))
            >>> sorted(peaked.metric_functions)
            ['cost', 'magnitude']
        """
        if "cost" in metrics:
            raise ValueError(
                "a metric cannot be called 'cost': the problem's cost is always the metric "
                "'cost'; give it another name, or replace the cost with dataclasses.replace"
            )
        for name, function in metrics.items():
            if not callable(function):
                raise ValueError(
                    f"metric {name!r} must be a function of the trace, got "
                    f"{type(function).__name__}"
                )

        def one_trace(key: Key) -> Trace:
            phi = jax.tree_util.tree_map(lambda leaf: leaf[0], self._draws(key, 1))
            return self.simulate(self.design, phi)

        trace = jax.eval_shape(one_trace, jax.random.key(0))
        for name, function in metrics.items():
            try:
                shape = jax.eval_shape(function, trace).shape
            except ValueError as error:
                raise ValueError(f"metric {name!r}: {error}") from None
            if shape != ():
                raise ValueError(
                    f"metric {name!r} must return a scalar, got an array of shape {shape}"
                )
        return dataclasses.replace(self, metrics={**dict(self.metrics or {}), **metrics})

    def with_constraints(self, constraints: Constraints) -> DesignProblem:
        """A new problem whose constraints are its own followed by `constraints(theta) >= 0`.

        Example:
            >>> capped = toy_problem.with_constraints(lambda theta: 2.0 - theta)
            >>> capped.constraints(jnp.array([1.0]))
            Array([1.], dtype=float64)
        """
        if not callable(constraints):
            raise ValueError(
                f"constraints must be a function theta -> vector, got {type(constraints).__name__}"
            )
        existing = self.constraints
        if existing is None:
            return dataclasses.replace(self, constraints=constraints)

        def joined(theta: Design) -> jax.Array:
            return jnp.concatenate(
                [jnp.atleast_1d(existing(theta)), jnp.atleast_1d(constraints(theta))]
            )

        return dataclasses.replace(self, constraints=joined)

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
        return self.evaluate_metrics(design, phis, (metric,), chunk_size)[metric]

    def evaluate_metrics(
        self,
        design: Design,
        phis: Exogenous,
        metrics: Sequence[str],
        chunk_size: int | None = None,
    ) -> dict[str, jax.Array]:
        """Several metrics of every simulation in a batch, each trace simulated once.

        Args:
            design: the design to simulate.
            phis: a batch of exogenous draws, as from `sample_exogenous`.
            metrics: the names of the metrics (`"cost"` or names in `metrics`).
            chunk_size: as in `evaluate`.

        Returns:
            Each metric by name, a vector with one value per simulation.

        Example:
            >>> problem = toy_problem.with_metrics(size=lambda trace: jnp.abs(trace))
            >>> phis = problem.sample_exogenous(jax.random.key(0), 8)
            >>> values = problem.evaluate_metrics(jnp.array([1.0]), phis, ("cost", "size"))
            >>> {name: vector.shape for name, vector in values.items()}
            {'cost': (8,), 'size': (8,)}
        """
        functions = {name: self.metric(name) for name in metrics}

        def one(pair: tuple[Design, Exogenous]) -> dict[str, jax.Array]:
            trace = self.simulate(*pair)
            values = {name: jnp.asarray(function(trace)) for name, function in functions.items()}
            for name, value in values.items():
                if value.shape != ():
                    raise ValueError(
                        f"metric {name!r} must return a scalar, got an array of shape {value.shape}"
                    )
            return values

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
        costs = self.evaluate(design, phis, "cost", chunk_size)
        return variance_regularized(costs, variance_weight)[0]
