"""The exogenous parameters of a problem as one vector of standard-normal coordinates.

A varying name whose law NumPyro can invert elementwise is mapped from standard-normal
coordinates u by its quantile function, x = F^-1(Φ(u)), so that u is exactly N(0, I) under the
prior: a normal name by its affine map, a name that NumPyro builds from normals by monotone
elementwise transforms (a `LogNormal`) through those transforms, any other univariate law with
an `icdf` and a `cdf` (uniform, exponential, half-normal, Cauchy, Laplace, Gumbel, truncated
laws) through them, a multivariate normal by x = loc + L u (L its Cholesky factor), and an
`Independent` or expanded name as its base law. Such a name's coordinates are "exact": a
sampler reversible for N(0, I) moves them with an acceptance that does not degrade with their
number.

A name without an invertible law in this NumPyro (a `Beta`, `Gamma` or `StudentT` needs
TensorFlow Probability for its `icdf`, a `Dirichlet` has none) keeps the unconstrained
coordinates of `assay.failure.unconstrained` (`biject_to(support)`); its prior density relative
to N(0, I) there is the `log_weight` a sampler must weigh. Frozen names stay at their values.

Φ(u) rounds to 1 above u of about 8.3 in double precision, where a quantile map through `icdf`
returns its law's upper end (infinite for an unbounded law); normal and log-normal names map
exactly at any u.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import numpyro.distributions as dist
from jax.flatten_util import ravel_pytree
from jax.scipy.special import ndtr, ndtri

from assay._types import Exogenous
from assay.failure.unconstrained import UnconstrainedSpace, unconstrained_space
from assay.problem import DesignProblem

__all__ = ["StandardNormalSpace", "standard_normal_space"]

_Maps = tuple[Callable[[jax.Array], jax.Array], Callable[[jax.Array], jax.Array]]
"""A name's map from standard-normal coordinates to its values, and the map back."""


@dataclasses.dataclass(frozen=True, eq=False)
class StandardNormalSpace:
    """The varying exogenous names of a problem as one flat vector `u`, N(0, I) where exact.

    Attributes:
        size: the length of `u`.
        exact: the names mapped by their quantile functions, whose coordinates are exactly
            standard normal under the prior.
        unconstrained: the other varying names, in unconstrained coordinates.
        frozen: the frozen names' values, broadcast to their distributions' shapes.
    """

    size: int
    exact: tuple[str, ...]
    unconstrained: tuple[str, ...]
    frozen: Mapping[str, jax.Array]
    _maps: Mapping[str, _Maps]
    _base: UnconstrainedSpace
    _unravel: Callable[[jax.Array], dict[str, jax.Array]]

    def vector(self, phi: Exogenous) -> jax.Array:
        """One exogenous draw (no batch axis) as its vector `u`."""
        with jax.numpy_rank_promotion("allow"):
            parts = {name: self._maps[name][1](phi[name]) for name in self.exact}
        transforms = self._base.transforms
        parts.update({name: transforms[name].inv(phi[name]) for name in self.unconstrained})
        return ravel_pytree(parts)[0].astype(jnp.result_type(float))

    def exogenous(self, u: jax.Array) -> Exogenous:
        """The exogenous draw (every name, frozen ones included) of a vector `u`."""
        parts = self._unravel(u)
        with jax.numpy_rank_promotion("allow"):
            phi = {name: self._maps[name][0](parts[name]) for name in self.exact}
        transforms, dtypes = self._base.transforms, self._base.dtypes
        phi.update({name: transforms[name](parts[name]) for name in self.unconstrained})
        every = {**{name: phi[name].astype(dtypes[name]) for name in phi}, **self.frozen}
        return {name: every[name] for name in sorted(every)}

    def log_weight(self, u: jax.Array) -> jax.Array:
        """The log of the prior's density at `u` over the N(0, I) density: 0 where every name
        is exact, else the unconstrained names' density (with the log-Jacobian of their maps)
        over the standard normal one of their coordinates."""
        parts = self._unravel(u)
        total = jnp.zeros((), jnp.result_type(float))
        for name in self.unconstrained:
            z = parts[name]
            total = total + self._base.name_log_density(name, z)
            total = total - jnp.sum(jax.scipy.stats.norm.logpdf(z))
        return total


def standard_normal_space(problem: DesignProblem, method: str) -> StandardNormalSpace:
    """The standard-normal coordinates of `problem`'s varying exogenous names.

    Args:
        problem: the design problem.
        method: the method that needs the space, for the error messages.

    Raises:
        ValueError: as `assay.failure.unconstrained.unconstrained_space` (a joint `sampler`, a
            discrete support, or one NumPyro cannot map to the real line).

    Example:
        >>> space = standard_normal_space(toy_problem, "subset")
        >>> space.size, space.exact, space.unconstrained
        (2, ('a', 'b'), ())
        >>> phi = space.exogenous(jnp.array([1.5, 0.0]))
        >>> float(phi["a"]), float(phi["b"])  # N(0, 1) at 1.5; the median of Uniform(0, 1)
        (1.5, 0.5)
        >>> float(space.log_weight(jnp.array([1.5, 0.0])))
        0.0
    """
    base = unconstrained_space(problem, method)
    shapes = {name: (*d.batch_shape, *d.event_shape) for name, d in base.distributions.items()}
    maps = {}
    for name, distribution in base.distributions.items():
        found = _quantile_maps(distribution)
        if found is not None and _works(found, shapes[name]):
            maps[name] = found
    template = {
        name: jnp.zeros(
            shapes[name] if name in maps else transform.inverse_shape(shapes[name]),
            jnp.result_type(float),
        )
        for name, transform in base.transforms.items()
    }
    flat, unravel = ravel_pytree(template)
    return StandardNormalSpace(
        size=int(flat.size),
        exact=tuple(name for name in base.transforms if name in maps),
        unconstrained=tuple(name for name in base.transforms if name not in maps),
        frozen=base.frozen,
        _maps=maps,
        _base=base,
        _unravel=unravel,
    )


def _quantile_maps(distribution: dist.Distribution) -> _Maps | None:
    """The elementwise map u -> F^-1(Φ(u)) of `distribution` and its inverse, or `None` where
    NumPyro's law is not one this module inverts."""
    if isinstance(distribution, dist.Normal):
        loc, scale = distribution.loc, distribution.scale
        return (lambda u: loc + scale * u), (lambda x: (x - loc) / scale)
    if isinstance(distribution, dist.MultivariateNormal):
        loc, tril = distribution.loc, distribution.scale_tril

        def forward(u: jax.Array) -> jax.Array:
            return loc + jnp.einsum("...ij,...j->...i", tril, u)

        def backward(x: jax.Array) -> jax.Array:
            centred = x - loc
            factor = jnp.broadcast_to(tril, (*centred.shape, centred.shape[-1]))
            return jax.scipy.linalg.solve_triangular(factor, centred[..., None], lower=True)[..., 0]

        return forward, backward
    if isinstance(distribution, dist.Independent | dist.ExpandedDistribution):
        return _quantile_maps(distribution.base_dist)
    if isinstance(distribution, dist.TransformedDistribution):
        inner = _quantile_maps(distribution.base_dist)
        transforms = distribution.transforms
        if inner is None or any(t.domain.event_dim or t.codomain.event_dim for t in transforms):
            return None
        try:
            sign = 1
            for transform in transforms:
                sign = sign * transform.sign
        except NotImplementedError:
            return None
        to_value, to_u = inner

        def forward(u: jax.Array) -> jax.Array:
            value = to_value(sign * u)  # a decreasing transform turns the lower tail up
            for transform in transforms:
                value = transform(value)
            return value

        def backward(x: jax.Array) -> jax.Array:
            for transform in reversed(transforms):
                x = transform.inv(x)
            return sign * to_u(x)

        return forward, backward
    if distribution.event_shape:
        return None
    return (lambda u: distribution.icdf(ndtr(u))), (lambda x: ndtri(distribution.cdf(x)))


def _works(maps: _Maps, shape: tuple[int, ...]) -> bool:
    """Whether both maps trace at `shape` (NumPyro raises for a law without `icdf` or `cdf`,
    or whose `icdf` needs TensorFlow Probability; a multivariate normal whose batch does not
    broadcast does not trace)."""
    probe = jax.ShapeDtypeStruct(shape, jnp.result_type(float))
    try:
        with jax.numpy_rank_promotion("allow"):
            for function in maps:
                if jax.eval_shape(function, probe).shape != shape:
                    return False
    except (NotImplementedError, ImportError, TypeError, ValueError):
        return False
    return True
