"""The random streams of a run, all in one place: each stage draws from its own key.

A run with seed `s` starts from `jax.random.key(s)` and folds in one stage constant per stage
(`OPTIMIZE`, `CERTIFY`, `FIT`, `FIGURES`, `SENSITIVITY`, `SCREEN`). A certificate then folds
in the block index: block `b` of the worst-case certificate draws from
`fold_in(certification_key(s), b)`. Every stage key is one fold away from the seed's key and
every block key two, so a stage key could equal a block key only by a collision of the hash
(the tests check blocks 0..10,000): the fit's key is not block 1's, as it was when the command
line folded 1 into the certificate's own key. `assay certify` and `assay sensitivity` with
`--seed s` draw the blocks, and fit with the key, that `assay run` with seed `s` uses.
`assay run --candidates` screens its candidates on `screening_key(s)`, apart from the
certificates' draws.

`assay run`, `assay optimize`, `assay sweep` and `assay ablate` optimize with the same key for
the same seed, so their optimizations of one problem start from the same sample set.

`assay failure-probability --seed s` draws from `failure_key(s)`, apart from every stage of a
run; `assay run` and `assay certify --challenge` search above an end point from
`challenge_key(s)`.

`assay coverage` studies synthetic parents, not a run: parent `i` of `PARENTS` with seed `s`
draws from `fold_in(key(s), i)` (`coverage_key`). Parent `i`'s key is then a run's stage `i`
key for the same seed; a study draws synthetic maxima and is never combined with a run.

Example:
    >>> stages = [optimization_key, certification_key, screening_key, sensitivity_key, fit_key]
    >>> others = [figures_key, battery_key, failure_key, challenge_key]
    >>> len({key_words(stage(0)) for stage in [*stages, *others]})  # all apart
    9
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

OPTIMIZE, CERTIFY, FIT, FIGURES, SENSITIVITY, BATTERY, SCREEN, FAILURE, CHALLENGE = range(9)
"""The stage constants folded into a seed's key."""

SEED_LIMIT = 2**63
"""Seeds are integers in [0, SEED_LIMIT): what `jax.random.key` takes as one integer."""


def check_seed(seed: Any) -> int:
    """The seed as an int, or a `ValueError` that says what a seed is.

    Example:
        >>> check_seed(7)
        7
    """
    if (
        isinstance(seed, bool)
        or not isinstance(seed, int | np.integer)
        or not 0 <= seed < SEED_LIMIT
    ):
        raise ValueError(f"seed must be an integer in [0, 2**63), got {seed!r}")
    return int(seed)


def _stage(seed: Any, stage: int) -> jax.Array:
    return jax.random.fold_in(jax.random.key(check_seed(seed)), stage)


def optimization_key(seed: int) -> jax.Array:
    """The key a run with this seed draws its optimization sample set from.

    Example:
        >>> optimization_key(0).shape
        ()
    """
    return _stage(seed, OPTIMIZE)


def certification_key(seed: int) -> jax.Array:
    """The key of a run's worst-case certificates (`assay run` and `assay certify`).

    Block `b` of each certificate draws from `fold_in(certification_key(seed), b)`; the
    initial and the optimized design are certified on the same draws (common random numbers).

    Example:
        >>> certification_key(0).shape
        ()
    """
    return _stage(seed, CERTIFY)


def screening_key(seed: int) -> jax.Array:
    """The key of a run's screening certificates (`assay run --candidates`).

    Apart from `certification_key`, so that the optimized design's certificate is computed on
    draws that did not choose it among the candidates (`assay.candidates`).

    Example:
        >>> screening_key(0).shape
        ()
    """
    return _stage(seed, SCREEN)


def sensitivity_key(seed: int) -> jax.Array:
    """The key of a run's sensitivity certificate (`assay run` and `assay sensitivity`).

    Example:
        >>> sensitivity_key(0).shape
        ()
    """
    return _stage(seed, SENSITIVITY)


def fit_key(seed: int) -> jax.Array:
    """The key of a run's Bayesian GEV fits (every certificate of the run, and `assay fit-gev`).

    It is folded from the seed's key, never from a certificate's key, so it is no block's key.

    Example:
        >>> fit_key(0).shape
        ()
    """
    return _stage(seed, FIT)


def figures_key(seed: int) -> jax.Array:
    """The key a case's `figures` hook draws its illustrative runs from.

    Example:
        >>> figures_key(0).shape
        ()
    """
    return _stage(seed, FIGURES)


def coverage_key(seed: int, parent: int) -> jax.Array:
    """The key of parent number `parent` of `assay.certify.coverage.PARENTS` in `assay
    coverage` (repetition `r` folds in `r`).

    Example:
        >>> coverage_key(0, 2).shape
        ()
    """
    if isinstance(parent, bool) or not isinstance(parent, int | np.integer) or parent < 0:
        raise ValueError(f"parent must be an index >= 0, got {parent!r}")
    return jax.random.fold_in(jax.random.key(check_seed(seed)), parent)


def battery_key(seed: int) -> jax.Array:
    """The key of `assay coverage --battery` (cell `i` of the battery folds in `i`).

    Example:
        >>> battery_key(0).shape
        ()
    """
    return _stage(seed, BATTERY)


def failure_key(seed: int) -> jax.Array:
    """The key of `assay failure-probability` with seed `seed`.

    Example:
        >>> key_words(failure_key(0)) != key_words(certification_key(0))
        True
    """
    return _stage(seed, FAILURE)


def challenge_key(seed: int) -> jax.Array:
    """The key of the search that `assay run` and `--challenge` run against an end point.

    Example:
        >>> key_words(challenge_key(0)) != key_words(failure_key(0))
        True
    """
    return _stage(seed, CHALLENGE)


def key_words(key: jax.Array) -> tuple[int, ...]:
    """A typed key's data as plain integers: what a store or a result records of its key.

    Example:
        >>> len(key_words(jax.random.key(0))) > 0
        True
    """
    return tuple(int(x) for x in np.asarray(jax.random.key_data(key)).ravel())
