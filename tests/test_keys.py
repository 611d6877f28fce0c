import jax
import numpy as np
import pytest

from assay import _keys
from assay.certify.coverage import PARENTS

BLOCKS = 10_001
"""Blocks 0..10,000: more than any certificate of the tests, the README or the paper uses."""


def key_data(key):
    return tuple(int(word) for word in np.asarray(jax.random.key_data(key)).ravel())


def block_key_data(key, blocks=BLOCKS):
    """The key data of blocks 0..blocks-1 of a certificate with this key: block b is
    fold_in(key, b), as the certificate draws them."""
    keys = jax.vmap(lambda b: jax.random.fold_in(key, b))(np.arange(blocks, dtype=np.uint32))
    return {tuple(int(word) for word in row) for row in np.asarray(jax.random.key_data(keys))}


def streams(seed):
    """Every key a run, `assay certify`, `assay fit-gev` or `assay coverage` takes from _keys."""
    named = {
        "optimize": _keys.optimization_key(seed),
        "certify": _keys.certification_key(seed),
        "sensitivity": _keys.sensitivity_key(seed),
        "fit": _keys.fit_key(seed),
        "figures": _keys.figures_key(seed),
        "screening": _keys.screening_key(seed),
    }
    named.update({f"coverage {i}": _keys.coverage_key(seed, i) for i in range(len(PARENTS))})
    return named


@pytest.mark.parametrize("seed", [0, 1, 12345])
def test_no_stream_is_a_block_key_of_a_certificate(seed):
    named = streams(seed)
    data = {name: key_data(key) for name, key in named.items()}
    for certificate in ("certify", "sensitivity"):
        blocks = block_key_data(named[certificate])
        assert len(blocks) == BLOCKS
        clashes = sorted(name for name, words in data.items() if words in blocks)
        assert clashes == [], f"{clashes} equal block keys of the {certificate} certificate"
    # No two stages of a run share a key, nor two parents of a coverage study. (Coverage keys
    # are fold_in(key(s), i), as before _keys, so stored studies and the README's figures
    # stay reproducible; parent i's key is then stage i's, but a coverage study draws
    # synthetic maxima and is never combined with a run.)
    run = [words for name, words in data.items() if not name.startswith("coverage")]
    coverage = [words for name, words in data.items() if name.startswith("coverage")]
    assert len(set(run)) == len(run) and len(set(coverage)) == len(coverage)


def test_the_old_command_line_fit_key_was_block_1():
    # What `assay certify` used before: the certificate keyed by key(seed) and the fit by
    # fold_in(key(seed), 1), which is that certificate's block 1. The check above catches it.
    key = jax.random.key(0)
    assert key_data(jax.random.fold_in(key, 1)) in block_key_data(key, blocks=2)


def test_streams_are_the_documented_folds_of_the_seed():
    seed_key = jax.random.key(7)
    for function, stage in [
        (_keys.optimization_key, _keys.OPTIMIZE),
        (_keys.certification_key, _keys.CERTIFY),
        (_keys.fit_key, _keys.FIT),
        (_keys.figures_key, _keys.FIGURES),
        (_keys.sensitivity_key, _keys.SENSITIVITY),
    ]:
        assert key_data(function(7)) == key_data(jax.random.fold_in(seed_key, stage))
    # The README states fold_in(key(s), 0) for the optimization; coverage keeps its old keys.
    assert _keys.OPTIMIZE == 0
    assert key_data(_keys.coverage_key(7, 3)) == key_data(jax.random.fold_in(seed_key, 3))


@pytest.mark.parametrize("seed", [-1, 2**63, True, 1.5, "0", None])
def test_a_seed_that_jax_cannot_take_is_refused(seed):
    with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 2\*\*63\)"):
        _keys.fit_key(seed)


def test_the_largest_seed_is_taken():
    assert _keys.check_seed(2**63 - 1) == 2**63 - 1
    assert _keys.certification_key(np.int64(2**63 - 1)).shape == ()


def test_a_coverage_parent_index_is_an_index():
    with pytest.raises(ValueError, match="parent must be an index >= 0"):
        _keys.coverage_key(0, -1)
