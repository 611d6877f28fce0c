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
    a float64 normal draw costs much more than a float32 one, and this class's draws cost less
    still (docs/performance.md). Noise for a simulation needs no more than float32's seven digits,
    so a case whose cost is dominated by drawing noise can use this in place of
    `numpyro.distributions.Normal`; the simulator casts the draws to its own precision.
    Densities are those of `Normal`.

    The draws are inverse-error-function transforms of uniforms made from 23 random mantissa
    bits each, as `jax.random.normal` makes them. Under float64 the bits come as 64-bit words
    split in two: JAX's (partitionable) threefry then hashes once per two variates, not once per
    variate. The hash is written out round by round here (`_threefry2x32`): the same bits as
    `jax.random.bits`, faster on XLA:CPU.

    Example:
        >>> SinglePrecisionNormal(0.0, 1.0).sample(jax.random.key(0), (3,)).dtype
        dtype('float32')
    """

    def sample(self, key: jax.Array, sample_shape: tuple[int, ...] = ()) -> jax.Array:
        """`sample_shape` draws, in float32."""
        inner = self.batch_shape + self.event_shape
        count, size = math.prod(sample_shape), math.prod(inner)
        # Scaled with the sample axis minor, then transposed: XLA:CPU scaled a (draws, 180)
        # array by a (180,) scale more slowly than this layout.
        standard = _standard_normal_float32(key, (size, count))
        loc = jnp.broadcast_to(jnp.asarray(self.loc, jnp.float32), inner).reshape(size, 1)
        scale = jnp.broadcast_to(jnp.asarray(self.scale, jnp.float32), inner).reshape(size, 1)
        return (loc + standard * scale).T.reshape(sample_shape + inner)


_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
"""Threefry-2x32's rotation constants, alternating every four rounds."""
_KEY_PARITY = 0x1BD11BDA
"""The constant of Threefry's key schedule (the third key word is k0 ^ k1 ^ this)."""


def _threefry2x32(key: jax.Array, x0: jax.Array, x1: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The Threefry-2x32 hash (20 rounds) of the counter pairs (x0, x1) under a key's two words.

    The algorithm of Salmon et al., "Parallel random numbers: as easy as 1, 2, 3" (SC 2011),
    which `jax.random` uses for its default keys, written out round by round: on XLA:CPU JAX
    runs its rounds as a loop over whole arrays; written out, XLA fuses the hash into one
    elementwise kernel, much faster (docs/performance.md).
    """
    words = jax.random.key_data(key)
    k0, k1 = words[..., 0], words[..., 1]
    schedule = (k0, k1, k0 ^ k1 ^ jnp.uint32(_KEY_PARITY))
    x0, x1 = x0 + schedule[0], x1 + schedule[1]
    for injection in range(1, 6):
        for rotation in _ROTATIONS[(injection - 1) % 2]:
            x0 = x0 + x1
            x1 = (x1 << jnp.uint32(rotation)) | (x1 >> jnp.uint32(32 - rotation))
            x1 = x1 ^ x0
        x0 = x0 + schedule[injection % 3]
        x1 = x1 + schedule[(injection + 1) % 3] + jnp.uint32(injection)
    return x0, x1


def _written_out_applies(key: jax.Array, words: int) -> bool:
    """Whether `_threefry2x32` reproduces `jax.random.bits` for this key and size: a typed
    threefry key under JAX's (default) partitionable counters, fewer than 2^32 hashes."""
    return (
        jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
        and str(jax.random.key_impl(key)) == "threefry2x32"
        and bool(jax.config.values["jax_threefry_partitionable"])
        and words < 2**32
    )


def _random_words(key: jax.Array, count: int) -> jax.Array:
    """`count` random 32-bit words: halves of 64-bit words where 64-bit integers are enabled.

    The words are those of `jax.random.bits` (64-bit words split high half first, or 32-bit
    words without x64), computed by `_threefry2x32` where it applies.
    """
    wide = jax.dtypes.canonicalize_dtype(jnp.uint64) == jnp.uint64
    hashes = -(-count // 2) if wide else count
    if not _written_out_applies(key, hashes):
        if not wide:
            return jax.random.bits(key, (count,), jnp.uint32)
        bits = jax.random.bits(key, (hashes,), jnp.uint64)
        high, low = (bits >> 32).astype(jnp.uint32), bits.astype(jnp.uint32)
    else:
        # jax.random.bits hashes the counters (i >> 32, i & 0xFFFFFFFF), i the flat index.
        counters = jax.lax.iota(jnp.uint32, hashes)
        high, low = _threefry2x32(key, jnp.zeros_like(counters), counters)
        if not wide:
            return high ^ low
    return jnp.stack([high, low], axis=-1).reshape(-1)[:count]


def _standard_normal_float32(key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Standard normal float32 variates: sqrt(2) erfinv(u), u uniform on (-1, 1)."""
    words = _random_words(key, math.prod(shape))
    # 23 bits as the mantissa of a float in [1, 2), shifted to [0, 1), then to [-1, 1).
    mantissa = (words >> 9) | jnp.uint32(0x3F800000)
    unit = jax.lax.bitcast_convert_type(mantissa, jnp.float32) - jnp.float32(1.0)
    lowest = np.nextafter(np.float32(-1.0), np.float32(0.0))
    uniform = jnp.maximum(lowest, unit * jnp.float32(2.0) - jnp.float32(1.0))
    return (jnp.float32(np.sqrt(2.0)) * jax.lax.erf_inv(uniform)).reshape(shape)
