"""Distributions for exogenous parameters, beyond what NumPyro offers."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist

__all__ = ["SinglePrecisionNormal"]


class SinglePrecisionNormal(dist.Normal):
    """A normal distribution whose draws are made and returned in float32.

    Certification draws hundreds of millions of noise values; under float64 (`jax_enable_x64`)
    a float64 normal draw took 28 ns on this project's CPU against 12 ns for `jax.random.normal`
    in float32 and 7 ns here. Noise for a simulation needs no more than float32's seven digits,
    so a case whose cost is dominated by drawing noise can use this in place of
    `numpyro.distributions.Normal`; the simulator casts the draws to its own precision.
    Densities are those of `Normal`.

    The draws are inverse-error-function transforms of uniforms made from 23 random mantissa
    bits each, as `jax.random.normal` makes them. Under float64 the bits come as 64-bit words
    split in two: JAX's (partitionable) threefry then hashes once per two variates, not once per
    variate, which halved the cost of the bits.

    Example:
        >>> SinglePrecisionNormal(0.0, 1.0).sample(jax.random.key(0), (3,)).dtype
        dtype('float32')
    """

    def sample(self, key: jax.Array, sample_shape: tuple[int, ...] = ()) -> jax.Array:
        """`sample_shape` draws, in float32."""
        inner = self.batch_shape + self.event_shape
        count, size = math.prod(sample_shape), math.prod(inner)
        # Scaled with the sample axis minor, then transposed: XLA:CPU scaled a (draws, 180)
        # array by a (180,) scale at a third of the speed of this layout.
        standard = _standard_normal_float32(key, (size, count))
        loc = jnp.broadcast_to(jnp.asarray(self.loc, jnp.float32), inner).reshape(size, 1)
        scale = jnp.broadcast_to(jnp.asarray(self.scale, jnp.float32), inner).reshape(size, 1)
        return (loc + standard * scale).T.reshape(sample_shape + inner)


def _random_words(key: jax.Array, count: int) -> jax.Array:
    """`count` random 32-bit words: halves of 64-bit words where 64-bit integers are enabled."""
    if jax.dtypes.canonicalize_dtype(jnp.uint64) != jnp.uint64:
        return jax.random.bits(key, (count,), jnp.uint32)
    wide = jax.random.bits(key, (-(-count // 2),), jnp.uint64)
    halves = jnp.stack([(wide >> 32).astype(jnp.uint32), wide.astype(jnp.uint32)], axis=-1)
    return halves.reshape(-1)[:count]


def _standard_normal_float32(key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Standard normal float32 variates: sqrt(2) erfinv(u), u uniform on (-1, 1)."""
    words = _random_words(key, math.prod(shape))
    # 23 bits as the mantissa of a float in [1, 2), shifted to [0, 1), then to [-1, 1).
    mantissa = (words >> 9) | jnp.uint32(0x3F800000)
    unit = jax.lax.bitcast_convert_type(mantissa, jnp.float32) - jnp.float32(1.0)
    lowest = np.nextafter(np.float32(-1.0), np.float32(0.0))
    uniform = jnp.maximum(lowest, unit * jnp.float32(2.0) - jnp.float32(1.0))
    return (jnp.float32(np.sqrt(2.0)) * jax.lax.erf_inv(uniform)).reshape(shape)
