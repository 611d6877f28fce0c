"""Distributions for exogenous parameters, beyond what NumPyro offers."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpyro.distributions as dist

__all__ = ["SinglePrecisionNormal"]


class SinglePrecisionNormal(dist.Normal):
    """A normal distribution whose draws are made and returned in float32.

    Certification draws hundreds of millions of noise values; under float64 (`jax_enable_x64`)
    a float64 normal draw took 28 ns on this project's CPU against 8 ns in float32. Noise for a
    simulation needs no more than float32's seven digits, so a case whose cost is dominated by
    drawing noise can use this in place of `numpyro.distributions.Normal`; the simulator casts
    the draws to its own precision. Densities are those of `Normal`.

    Example:
        >>> noise = SinglePrecisionNormal(0.0, 0.1).expand([60, 3]).to_event(2)
        >>> noise.sample(jax.random.key(0), (4,)).dtype
        dtype('float32')
    """

    def sample(self, key: jax.Array, sample_shape: tuple[int, ...] = ()) -> jax.Array:
        """`sample_shape` draws, in float32."""
        shape = sample_shape + self.batch_shape + self.event_shape
        standard = jax.random.normal(key, shape, dtype=jnp.float32)
        loc = jnp.broadcast_to(jnp.asarray(self.loc, jnp.float32), shape)
        scale = jnp.broadcast_to(jnp.asarray(self.scale, jnp.float32), shape)
        return loc + standard * scale
