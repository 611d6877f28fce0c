import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

from assay.distributions import SinglePrecisionNormal, _random_words, _written_out_applies


def test_draws_are_float32_with_the_right_moments():
    draws = np.asarray(SinglePrecisionNormal(1.5, 0.2).sample(jax.random.key(0), (200_000,)))
    assert draws.dtype == np.float32
    # Standard errors: 0.2 / sqrt(n) = 4.5e-4 for the mean, 0.2^2 * sqrt(2 / n) = 1.3e-4 for
    # the variance; 5 standard errors each.
    assert abs(draws.mean() - 1.5) < 5 * 0.2 / np.sqrt(draws.size)
    assert abs(draws.var() - 0.04) < 5 * 0.04 * np.sqrt(2 / draws.size)


def test_expanded_events_keep_shape_and_density():
    noise = SinglePrecisionNormal(jnp.zeros(3), jnp.array([0.1, 0.2, 0.3])).expand([4, 3])
    sample = noise.to_event(2).sample(jax.random.key(1), (5,))
    assert sample.shape == (5, 4, 3) and sample.dtype == jnp.float32
    reference = dist.Normal(jnp.zeros(3), jnp.array([0.1, 0.2, 0.3])).expand([4, 3])
    with jax.numpy_rank_promotion("allow"):  # numpyro's log_prob broadcasts by rank
        np.testing.assert_allclose(noise.log_prob(sample), reference.log_prob(sample), rtol=1e-12)


def test_it_is_a_numpyro_distribution_for_design_problems():
    assert isinstance(SinglePrecisionNormal(0.0, 1.0), dist.Distribution)
    with pytest.raises(ValueError):
        SinglePrecisionNormal(0.0, -1.0, validate_args=True)


@pytest.mark.parametrize("x64", [True, False])
def test_standard_draws_follow_the_normal_law_to_the_tails(x64):
    import scipy.stats

    with jax.enable_x64(x64):
        draws = SinglePrecisionNormal(0.0, 1.0).sample(jax.random.key(2), (200_001,))
    draws = np.asarray(draws, dtype=np.float64)
    assert draws.shape == (200_001,) and np.all(np.isfinite(draws))
    # Kolmogorov-Smirnov: the 0.1% critical value of D for n = 200,001 is 1.95 / sqrt(n).
    statistic = scipy.stats.kstest(draws, "norm").statistic
    assert statistic < 1.95 / np.sqrt(draws.size)
    # Beyond 4 sigma: expected n * 2 * Phi(-4) = 12.7 draws; Poisson bounds at about 0.1%
    # are 3 and 26.
    beyond = int(np.sum(np.abs(draws) > 4.0))
    assert 3 <= beyond <= 26


def test_an_odd_number_of_draws_splits_the_64_bit_words_correctly():
    draws = np.asarray(SinglePrecisionNormal(0.0, 1.0).sample(jax.random.key(3), (7,)))
    assert draws.shape == (7,) and len(set(draws.tolist())) == 7


def _bits_of_jax_random(key, count, x64):
    """The 32-bit words `_random_words` must give: those of `jax.random.bits`, 64-bit words split
    high half first under x64."""
    if not x64:
        return np.asarray(jax.random.bits(key, (count,), jnp.uint32))
    wide = np.asarray(jax.random.bits(key, (-(-count // 2),), jnp.uint64))
    return np.stack([wide >> np.uint64(32), wide & np.uint64(0xFFFFFFFF)], -1).reshape(-1)[:count]


@pytest.mark.parametrize("x64", [True, False])
@pytest.mark.parametrize("count", [1, 7, 4096])
def test_the_written_out_hash_gives_the_bits_of_jax_random(x64, count):
    with jax.enable_x64(x64):
        key = jax.random.key(11)
        assert _written_out_applies(key, count)
        got = np.asarray(jax.jit(_random_words, static_argnums=1)(key, count))
        expected = _bits_of_jax_random(key, count, x64)
    assert got.dtype == np.uint32
    np.testing.assert_array_equal(got, expected.astype(np.uint32))


@pytest.mark.parametrize(
    "make_key",
    [lambda: jax.random.key(5, impl="rbg"), lambda: jax.random.PRNGKey(5)],
    ids=["rbg key", "raw uint32 key"],
)
def test_other_keys_fall_back_to_jax_random(make_key):
    with jax.enable_x64(True):
        key = make_key()
        assert not _written_out_applies(key, 9)
        np.testing.assert_array_equal(_random_words(key, 9), _bits_of_jax_random(key, 9, True))


def test_non_partitionable_counters_fall_back_to_jax_random():
    with jax.enable_x64(False), jax.threefry_partitionable(False):
        key = jax.random.key(5)
        assert not _written_out_applies(key, 9)
        np.testing.assert_array_equal(_random_words(key, 9), _bits_of_jax_random(key, 9, False))
