"""Batched GEV fits and profile limits against the one-sample SciPy path in gev.py."""

import math

import jax
import numpy as np
import pytest
import scipy.stats

from assay.certify.batched import fit_gev_batch, profile_excess, quantile_upper_limit
from assay.certify.gev import fit_gev
from assay.certify.gev_distribution import gev_sample

CRIT = float(scipy.stats.chi2.ppf(2 * 0.97 - 1, 1)) / 2


@pytest.fixture(scope="module")
def samples():
    rows = [
        np.asarray(gev_sample(jax.random.key(i), 2.0, 1.5, xi, (3, 200)))
        for i, xi in enumerate((-0.4, 0.0, 0.3))
    ]
    return np.concatenate(rows)


def test_fits_match_scipy_maximum_likelihood(samples):
    fits = fit_gev_batch(samples)
    assert fits.regular.all()
    for row, data in enumerate(samples):
        reference = fit_gev(data)
        # Both optimizers stop at a gradient near 1e-5..1e-10 of a likelihood whose curvature
        # in xi is ~n = 200: the estimates agree to ~1e-6, the likelihoods to ~1e-9.
        assert fits.xi[row] == pytest.approx(reference.xi, abs=1e-5)
        assert fits.mu[row] == pytest.approx(reference.mu, abs=1e-5)
        assert fits.sigma[row] == pytest.approx(reference.sigma, rel=1e-5)
        assert fits.nll[row] == pytest.approx(reference.nll, abs=1e-7)


def test_upper_limits_match_scipy_profile_and_sit_on_the_cut(samples):
    fits = fit_gev_batch(samples)
    limits = quantile_upper_limit(fits, 0.97, CRIT)
    for row, data in enumerate(samples):
        reference = fit_gev(data).bound(0.97, 0.97, "coherent")
        assert limits[row] == pytest.approx(reference, rel=1e-6)
    # The profile at the limit has risen exactly the critical value.
    np.testing.assert_allclose(profile_excess(fits, 0.97, limits), CRIT, rtol=1e-6)
    # A larger rise gives a larger limit; no rise gives the estimate itself.
    wider = quantile_upper_limit(fits, 0.97, 2 * CRIT)
    assert np.all(wider > limits)
    estimates = np.asarray([fit_gev(data).quantile(0.97) for data in samples[:2]], dtype=np.float64)
    np.testing.assert_allclose(quantile_upper_limit(fits, 0.97, 0.0)[:2], estimates, rtol=1e-6)


def test_a_heavy_tail_profile_is_followed_past_the_support_edge():
    # For xi ~ 0.8 raising the quantile pushes the lower end point past the smallest datum;
    # the batched profile raises sigma to stay feasible, where SciPy's walk stops early.
    data = np.asarray(gev_sample(jax.random.key(1), 2.0, 1.5, 0.8, (8, 200)))
    fits = fit_gev_batch(data)
    limits = quantile_upper_limit(fits, 0.97, CRIT)
    np.testing.assert_allclose(profile_excess(fits, 0.97, limits), CRIT, rtol=1e-6)
    assert np.all(limits > np.asarray(fits.mu))


def test_irregular_fits_are_flagged():
    # Maxima whose density diverges at the end point (xi = -2): the likelihood is unbounded
    # and the search stops at xi = -1.
    u = np.random.default_rng(0).uniform(size=(4, 200))
    data = 1.0 - u**2
    fits = fit_gev_batch(data)
    assert not fits.regular.any()
    assert np.all(fits.xi <= -1 + 1e-6)


def test_bad_input():
    with pytest.raises(ValueError, match=r"\(B, n\) array"):
        fit_gev_batch(np.zeros(20))
    bad = np.ones((2, 20))
    bad[1, 3] = math.nan
    with pytest.raises(ValueError, match=r"rows \[1\] hold NaN"):
        fit_gev_batch(bad)
    with pytest.raises(ValueError, match=r"rows \[0\] are constant"):
        fit_gev_batch(np.ones((1, 20)))
    fits = fit_gev_batch(np.asarray(gev_sample(jax.random.key(0), 0.0, 1.0, 0.0, (1, 50))))
    with pytest.raises(ValueError, match="probability"):
        quantile_upper_limit(fits, 1.0, CRIT)
    with pytest.raises(ValueError, match="non-negative"):
        quantile_upper_limit(fits, 0.97, -1.0)
