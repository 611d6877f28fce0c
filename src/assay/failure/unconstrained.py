"""The exogenous parameters of a problem as one vector of real numbers, for samplers that move.

Each varying name is mapped to unconstrained space by NumPyro's `biject_to(support)`: the
identity for a normal, a logit for a uniform, a log for a positive law. The density of the
vector is the prior's, times the Jacobian of the map back (`UnconstrainedSpace.log_density`),
so a sampler of that density samples the prior in the problem's own coordinates. Frozen names
stay at their values and are not part of the vector.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import numpyro.distributions as dist
from jax.flatten_util import ravel_pytree
from numpyro.distributions.transforms import Transform, biject_to

from assay._types import Exogenous
from assay.problem import DesignProblem

__all__ = ["UnconstrainedSpace", "unconstrained_space"]


@dataclasses.dataclass(frozen=True, eq=False)
class UnconstrainedSpace:
    """The varying exogenous names of a problem as one flat vector `z` of real numbers.

    Attributes:
        size: the length of `z`.
        transforms: each varying name's map from its unconstrained shape to its support.
        distributions: each varying name's distribution.
        frozen: the frozen names' values, broadcast to their distributions' shapes.
        dtypes: the dtype of each name's draws, which `exogenous` casts back to.
    """

    size: int
    transforms: Mapping[str, Transform]
    distributions: Mapping[str, dist.Distribution]
    frozen: Mapping[str, jax.Array]
    dtypes: Mapping[str, jnp.dtype]
    _unravel: Callable[[jax.Array], dict[str, jax.Array]]

    def vector(self, phi: Exogenous) -> jax.Array:
        """One exogenous draw (no batch axis) as its unconstrained vector."""
        parts = {name: transform.inv(phi[name]) for name, transform in self.transforms.items()}
        return ravel_pytree(parts)[0].astype(jnp.result_type(float))

    def exogenous(self, z: jax.Array) -> Exogenous:
        """The exogenous draw (every name, frozen ones included) of an unconstrained vector."""
        parts = self._unravel(z)
        phi = {
            name: transform(parts[name]).astype(self.dtypes[name])
            for name, transform in self.transforms.items()
        }
        every = {**phi, **self.frozen}
        return {name: every[name] for name in sorted(every)}

    def log_density(self, z: jax.Array) -> jax.Array:
        """The prior's log density at `z`, with the log-Jacobian of the map to the supports."""
        parts = self._unravel(z)
        total = jnp.zeros((), jnp.result_type(float))
        for name in self.transforms:
            total = total + self.name_log_density(name, parts[name])
        return total

    def name_log_density(self, name: str, z: jax.Array) -> jax.Array:
        """One name's prior log density at its unconstrained coordinates `z` (its own shape,
        not the flat vector), with the log-Jacobian of its map to the support."""
        transform = self.transforms[name]
        # numpyro broadcasts parameters by rank promotion (as in assay._batch).
        with jax.numpy_rank_promotion("allow"):
            value = transform(z)
            density = jnp.sum(self.distributions[name].log_prob(value))
            return density + jnp.sum(transform.log_abs_det_jacobian(z, value))


def unconstrained_space(problem: DesignProblem, method: str) -> UnconstrainedSpace:
    """The unconstrained space of `problem`'s varying exogenous names, or why there is none.

    Args:
        problem: the design problem.
        method: the method that needs the space, for the error messages.

    Raises:
        ValueError: the problem draws its names jointly (a `sampler`), so no name has a density
            of its own; or a varying name has a discrete support, or one NumPyro cannot map to
            the real line.

    Example:
        >>> space = unconstrained_space(toy_problem, "subset")
        >>> space.size, sorted(space.exogenous(jnp.zeros(2)))
        (2, ['a', 'b'])
        >>> float(space.exogenous(jnp.zeros(2))["b"])  # the middle of Uniform(0, 1)
        0.5
    """
    if problem.sampler is not None:
        raise ValueError(
            f"method={method!r} needs the density of every exogenous name, but this problem "
            "draws its names jointly with a sampler, whose density is unknown; use "
            "method='mc', or declare the names as independent distributions"
        )
    transforms: dict[str, Transform] = {}
    for name in problem.varying:
        support = problem.exogenous[name].support
        if support.is_discrete:
            raise ValueError(
                f"exogenous name {name!r} has a discrete support ({support}); method={method!r} "
                f"moves every name continuously: freeze it (problem.freeze({name}=...)) or use "
                "method='mc'"
            )
        try:
            transforms[name] = biject_to(support)
        except NotImplementedError:
            raise ValueError(
                f"exogenous name {name!r} has a support ({support}) that NumPyro cannot map to "
                f"the real line; freeze it (problem.freeze({name}=...)) or use method='mc'"
            ) from None
    if not transforms:
        raise ValueError(
            f"method={method!r} needs a varying exogenous name, but every name is frozen "
            f"({sorted(problem.frozen)}); unfreeze one, or use method='mc'"
        )
    distributions = {name: problem.exogenous[name] for name in transforms}
    draws = jax.eval_shape(lambda key: problem.sample_exogenous(key, 1), jax.random.key(0))
    shapes = {name: (*d.batch_shape, *d.event_shape) for name, d in problem.exogenous.items()}
    template = {
        name: jnp.zeros(transform.inverse_shape(shapes[name]), jnp.result_type(float))
        for name, transform in transforms.items()
    }
    flat, unravel = ravel_pytree(template)
    frozen = {
        name: jnp.broadcast_to(jnp.asarray(value, jnp.result_type(float)), shapes[name])
        for name, value in problem.frozen.items()
    }
    return UnconstrainedSpace(
        size=int(flat.size),
        transforms=transforms,
        distributions=distributions,
        frozen=frozen,
        dtypes={name: draws[name].dtype for name in transforms},
        _unravel=unravel,
    )
