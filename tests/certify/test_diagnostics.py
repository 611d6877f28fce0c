"""GEV fit diagnostics: envelopes, bootstrap band, bound profile, Anderson-Darling, stability."""

import dataclasses
import itertools
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.optimize
import scipy.stats

from assay.certify.diagnostics import (
    ADTest,
    GEVDiagnostics,
    Stability,
    anderson_darling,
    block_size_stability,
    gev_diagnostics,
)
from assay.certify.diagnostics_anderson_darling import _ad_pvalue
from assay.certify.diagnostics_block_size import _doubled
from assay.certify.gev import fit_gev
from assay.certify.gev_distribution import gev_quantile, gev_sample

TRUE = (0.0, 1.0, -0.1)
N = 200  # one sample size throughout, so the batch fitter compiles once


@pytest.fixture(scope="module")
def maxima():
    return np.asarray(gev_sample(jax.random.key(0), *TRUE, (N,)))


@pytest.fixture(scope="module")
def fit(maxima):
    return fit_gev(maxima)


@pytest.fixture(scope="module")
def diag(fit):
    return gev_diagnostics(fit, key=jax.random.key(1))


def genextreme(params):
    mu, sigma, xi = params
    return scipy.stats.genextreme(-xi, loc=mu, scale=sigma)


# --------------------------------------------------------------------------------------------
# gev_diagnostics
# --------------------------------------------------------------------------------------------


def test_panels_follow_their_definitions(diag, fit, maxima):
    x = np.sort(maxima)
    positions = np.arange(1, N + 1) / (N + 1)
    model = genextreme(diag.params)  # scipy as the independent reference for the curves
    p, q, r = diag.probability, diag.quantile, diag.return_level
    np.testing.assert_allclose(p.empirical, positions, rtol=1e-15)
    np.testing.assert_allclose(p.model, model.cdf(x), rtol=1e-10)
    np.testing.assert_array_equal(q.empirical, x)
    np.testing.assert_allclose(q.model, model.ppf(positions), rtol=1e-10)
    # the quantile envelope is the probability envelope mapped through the fitted quantiles
    np.testing.assert_allclose(q.lower, model.ppf(p.lower), rtol=1e-9)
    np.testing.assert_allclose(q.upper, model.ppf(p.upper), rtol=1e-9)
    assert np.all(p.lower < p.upper) and np.all((p.lower > 0) & (p.upper < 1))
    assert r.periods[0] == pytest.approx(1.1) and r.periods[-1] == pytest.approx(10 * N)
    assert np.all(np.diff(np.log(r.periods)) == pytest.approx(np.log(r.periods[1] / r.periods[0])))
    np.testing.assert_allclose(r.level, model.ppf(1 - 1 / r.periods), rtol=1e-10)
    np.testing.assert_allclose(r.empirical_periods, 1 / (1 - positions))
    np.testing.assert_array_equal(r.empirical_levels, x)
    assert np.all(r.lower < r.level) and np.all(r.level < r.upper)
    assert r.refits + r.irregular == diag.simulations == 1000
    assert r.irregular < 50 and diag.warnings == ()
    assert diag.params == (fit.mu, fit.sigma, fit.xi) and diag.n == N and diag.band == 0.95


def test_same_key_same_diagnostics(fit):
    first, again, other = (
        gev_diagnostics(fit, key=jax.random.key(k), simulations=250) for k in (1, 1, 2)
    )
    np.testing.assert_array_equal(again.probability.lower, first.probability.lower)
    np.testing.assert_array_equal(again.return_level.upper, first.return_level.upper)
    assert not np.array_equal(other.probability.lower, first.probability.lower)


def _nominal(probs, draws):
    """Expected coverage of a new draw by numpy's linear-interpolation quantiles of `draws`
    i.i.d. draws: the ranks 1 + p (draws - 1) of the two edges, over draws + 1."""
    ranks = 1 + np.asarray(probs) * (draws - 1)
    return (ranks[1] - ranks[0]) / (draws + 1)


@pytest.mark.slow
def test_bands_cover_at_nominal_rate_on_gev_data():
    reps, sims = 40, 250
    data = np.asarray(gev_sample(jax.random.key(10), *TRUE, (reps, N)))
    point_cover, curve_cover = [], []
    for r in range(reps):
        d = gev_diagnostics(
            fit_gev(data[r]),
            key=jax.random.fold_in(jax.random.key(11), r),
            simulations=sims,
            profile_points=5,
        )
        p, q, rl = d.probability, d.quantile, d.return_level
        inside = (p.model >= p.lower) & (p.model <= p.upper)
        inside_q = (q.empirical >= q.lower) & (q.empirical <= q.upper)
        # the same event in both plots, up to rounding at an edge
        assert np.sum(inside != inside_q) <= 1
        point_cover.append(inside.mean())
        truth = np.asarray(gev_quantile(1 - 1 / rl.periods, *TRUE))
        curve_cover.append((truth >= rl.lower) & (truth <= rl.upper))
        assert rl.refits >= 0.95 * sims
    nominal = _nominal([0.025, 0.975], sims)  # 0.942 for 250 draws
    # The datasets are independent, so their pointwise coverages are i.i.d.: their mean is
    # within 3.5 standard errors (estimated from their spread) of the nominal rate.
    cover = np.asarray(point_cover)
    assert abs(cover.mean() - nominal) < 3.5 * cover.std(ddof=1) / math.sqrt(reps)
    # The return-level band at 10 and 100 blocks: each dataset covers or not, a binomial
    # with the nominal rate; allow 3.5 binomial standard errors below it.
    curves = np.asarray(curve_cover)
    periods = d.return_level.periods
    for period in (10.0, 100.0):
        rate = curves[:, np.argmin(np.abs(periods - period))].mean()
        assert rate >= nominal - 3.5 * math.sqrt(nominal * (1 - nominal) / reps)


def _scipy_profile_deviance(data, fit, content, value):
    """Profile deviance of the `content` quantile at `value`, by Nelder-Mead on scipy's GEV."""
    gp = -math.log(-math.log(content))

    def nll(phi):
        sigma, xi = math.exp(phi[0]), phi[1]
        mu = value - sigma * (math.expm1(xi * gp) / xi if abs(xi) > 1e-12 else gp)
        ll = scipy.stats.genextreme.logpdf(data, -xi, loc=mu, scale=sigma).sum()
        return -ll if np.isfinite(ll) else 1e10

    starts = [[math.log(fit.sigma), fit.xi], [math.log(fit.sigma), 0.0]]
    opts = {"xatol": 1e-10, "fatol": 1e-12, "maxiter": 20000, "maxfev": 40000}
    best = min(
        (scipy.optimize.minimize(nll, s, method="Nelder-Mead", options=opts) for s in starts),
        key=lambda res: res.fun,
    )
    return 2 * (best.fun - fit.nll)


def test_profile_minimum_at_mle_and_cut_at_bound(diag, fit, maxima):
    prof = diag.profile
    k = prof.values.size
    center = (k - 1) // 2
    assert k == 21 and np.all(np.diff(prof.values) > 0)
    assert prof.values[center] == prof.estimate == pytest.approx(float(fit.quantile(0.97)))
    assert abs(prof.deviance[center]) < 1e-6
    assert prof.deviance.min() > -1e-6
    assert np.all(np.diff(prof.deviance[center:]) > 0)  # rises on both sides of the MLE
    assert np.all(np.diff(prof.deviance[: center + 1]) < 0)
    assert prof.cut == pytest.approx(scipy.stats.chi2.ppf(2 * 0.97 - 1, 1), rel=1e-12)
    assert prof.bound == fit.bound(0.97, 0.97, "coherent")
    # the bound lies in the grid interval where the upper branch crosses the cut
    j = center + int(np.argmax(prof.deviance[center:] >= prof.cut))
    assert prof.values[j - 1] < prof.bound <= prof.values[j]
    assert prof.deviance[j - 1] < prof.cut <= prof.deviance[j]
    # independent reference: the profile by Nelder-Mead on scipy's density, at the bound (where
    # it must equal the cut) and at three grid points; Nelder-Mead's tolerances give the
    # minimum to about 1e-9, so 1e-5 on the deviance is loose
    assert _scipy_profile_deviance(maxima, fit, 0.97, prof.bound) == pytest.approx(
        prof.cut, abs=1e-5
    )
    for i in (2, center + 3, k - 1):
        assert _scipy_profile_deviance(maxima, fit, 0.97, prof.values[i]) == pytest.approx(
            prof.deviance[i], abs=1e-5
        )


def test_round_trip_through_json(diag):
    text = json.dumps(diag.to_dict())
    back = GEVDiagnostics.from_dict(json.loads(text))
    assert back.params == diag.params and back.warnings == diag.warnings
    for part in ("probability", "quantile", "return_level", "profile"):
        a, b = getattr(diag, part), getattr(back, part)
        for f in dataclasses.fields(a):
            np.testing.assert_array_equal(getattr(b, f.name), getattr(a, f.name))
    assert back.to_dict() == json.loads(text)
    assert json.loads(text)["probability"]["outside"] == diag.probability.outside


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"content": 1.0}, "content"),
        ({"confidence": 0.4}, "confidence"),
        ({"band": 1.0}, "band"),
        ({"simulations": 5}, "simulations"),
        ({"profile_points": 20}, "profile_points"),
        ({"key": 0}, "random key"),
    ],
)
def test_diagnostics_reject_bad_arguments(fit, change, match):
    kwargs = {"key": jax.random.key(0)} | change
    with pytest.raises(ValueError, match=match):
        gev_diagnostics(fit, **kwargs)


def test_diagnostics_need_a_likelihood_fit(fit):
    with pytest.raises(ValueError, match="maximum-likelihood fit"):
        gev_diagnostics(dataclasses.replace(fit, method="bayes"), key=jax.random.key(0))
    with pytest.raises(ValueError, match="GEVFit"):
        gev_diagnostics(np.zeros(20), key=jax.random.key(0))


# --------------------------------------------------------------------------------------------
# Anderson-Darling
# --------------------------------------------------------------------------------------------


def _a2_uniform(u):
    """Textbook A^2 of rows of uniforms (Anderson & Darling 1954)."""
    u = np.sort(u, axis=-1)
    n = u.shape[-1]
    i = np.arange(1, n + 1)
    return -n - np.sum((2 * i - 1) * (np.log(u) + np.log1p(-u[..., ::-1])), axis=-1) / n


def _a2_limit_upper(z, terms=2000):
    """P(A^2 > z) in the limit, by Imhof's inversion of the characteristic function of
    sum_j Y_j / (j (j + 1)), Y_j i.i.d. chi^2_1 (the limit law); the terms past `terms` are
    replaced by their mean (1 / (terms + 1)), their variance being below 1e-9."""
    lam = 1.0 / (np.arange(1, terms + 1) * np.arange(2, terms + 2))
    x = z - 1.0 / (terms + 1)

    def f(u):
        theta = 0.5 * np.sum(np.arctan(lam * u)) - x * u / 2
        log_rho = 0.25 * np.sum(np.log1p((lam * u) ** 2))
        return math.sin(theta) * math.exp(-log_rho) / u

    edges = np.concatenate([[0.0], np.linspace(5, 200, 40), np.geomspace(250, 1e6, 60)])
    total = sum(
        scipy.integrate.quad(f, a, b, limit=500, epsabs=1e-14, epsrel=1e-12)[0]
        for a, b in itertools.pairwise(edges)
    )
    return 0.5 + total / math.pi


def test_ad_limit_distribution_against_imhof_inversion():
    # Marsaglia & Marsaglia state an error of a few 1e-6; against this inversion the largest
    # difference seen is 2e-5 (near A^2 = 1), so 3e-5.
    for z in (0.3, 1.0, 1.933, 2.492, 5.0):
        assert _ad_pvalue(z, 10**9) == pytest.approx(_a2_limit_upper(z), abs=3e-5)
    # Stephens' (1974) table for a fully specified null: 10% at 1.933, 5% at 2.492
    assert _ad_pvalue(1.933, 10**9) == pytest.approx(0.10, abs=1e-4)
    assert _ad_pvalue(2.492, 10**9) == pytest.approx(0.05, abs=1e-4)


@pytest.mark.parametrize("n", [5, 10, 40])
def test_ad_pvalue_against_monte_carlo_of_uniforms(n):
    reps = 200_000
    a2 = _a2_uniform(np.random.default_rng(n).uniform(size=(reps, n)))
    for z in (0.3, 0.7, 1.5, 2.5, 4.0):
        empirical = np.mean(a2 >= z)
        se = math.sqrt(empirical * (1 - empirical) / reps)
        # 4.5 binomial standard errors (15 comparisons: a false failure has chance 1e-4)
        assert _ad_pvalue(z, n) == pytest.approx(empirical, abs=4.5 * se + 3e-5)


def test_ad_against_scipy_goodness_of_fit(fit):
    heldout = np.asarray(gev_sample(jax.random.key(3), *TRUE, (30,)))
    known = {"c": -fit.xi, "loc": fit.mu, "scale": fit.sigma}
    for x in (heldout, heldout + 0.6):  # one that fits, one shifted up
        test = anderson_darling(fit, x)
        ref = scipy.stats.goodness_of_fit(
            scipy.stats.genextreme,
            x,
            known_params=known,
            statistic="ad",
            n_mc_samples=9999,
            rng=np.random.default_rng(0),
        )
        assert test.statistic == pytest.approx(ref.statistic, rel=1e-10)
        assert test.statistic == pytest.approx(_a2_uniform(genextreme(test.params).cdf(x)))
        # scipy's p-value is a Monte Carlo estimate from 9999 draws: 4 binomial standard errors
        se = math.sqrt(max(ref.pvalue * (1 - ref.pvalue), 1e-3) / 9999)
        assert test.p_value == pytest.approx(ref.pvalue, abs=4 * se)
        assert test.n == 30 and test.params == (fit.mu, fit.sigma, fit.xi)


def test_ad_pvalues_uniform_under_the_null(fit):
    # held-out maxima drawn from the fitted GEV itself: the p-values must be U(0, 1)
    reps = 1000
    heldout = np.asarray(gev_sample(jax.random.key(4), fit.mu, fit.sigma, fit.xi, (reps, 30)))
    p = np.array([anderson_darling(fit, row).p_value for row in heldout])
    # with a correct p-value this KS p-value is itself uniform: below 1e-3 once in 1000
    assert scipy.stats.kstest(p, "uniform").pvalue > 1e-3


def test_ad_small_for_a_wrong_model(fit):
    heavier = np.asarray(gev_sample(jax.random.key(5), 0.0, 1.0, 0.3, (100,)))
    test = anderson_darling(fit, heavier)
    assert test.p_value < 1e-3 and test.rejected and "Reject" in test.conclusion
    assert not anderson_darling(
        fit, np.asarray(gev_sample(jax.random.key(6), *TRUE, (100,)))
    ).rejected


@pytest.mark.slow
def test_ad_refit_pvalues_uniform_when_the_fit_is_estimated():
    # fitted and held-out maxima from one GEV, as many held out as fitted: the fully specified
    # p-value ignores the fit's estimation error (see the docstring); the calibrated one is
    # uniform, so its KS p-value falls below 1e-3 once in 1000, and its rejections at 0.05
    # stay within the 0.999 quantile of Binomial(reps, 0.05)
    reps = 50
    data = np.asarray(gev_sample(jax.random.key(30), *TRUE, (reps, 2 * N)))
    tests = [
        anderson_darling(
            fit_gev(row[:N]),
            row[N:],
            key=jax.random.fold_in(jax.random.key(31), i),
            simulations=250,
        )
        for i, row in enumerate(data)
    ]
    p = np.array([t.p_value_refit for t in tests])
    assert scipy.stats.kstest(p, "uniform").pvalue > 1e-3
    assert sum(t.rejected for t in tests) <= scipy.stats.binom.ppf(0.999, reps, 0.05)
    assert all(t.refits >= 0.95 * 250 for t in tests)


def test_ad_refit_pvalue_small_for_a_wrong_model(fit):
    heavier = np.asarray(gev_sample(jax.random.key(5), 0.0, 1.0, 0.3, (100,)))
    test = anderson_darling(fit, heavier, key=jax.random.key(9), simulations=250)
    assert test.p_value_refit < 0.02 and test.rejected and test.refits >= 0.95 * 250
    assert ADTest.from_dict(json.loads(json.dumps(test.to_dict()))) == test
    with pytest.raises(ValueError, match="MLE fit"):
        anderson_darling(dataclasses.replace(fit, method="bayes"), heavier, key=jax.random.key(0))
    with pytest.raises(ValueError, match="simulations"):
        anderson_darling(fit, heavier, key=jax.random.key(0), simulations=3)


def test_ad_held_out_maximum_beyond_the_end_point(fit):
    assert fit.xi < 0
    end = fit.mu - fit.sigma / fit.xi
    x = np.asarray(gev_sample(jax.random.key(7), *TRUE, (20,)))
    x = np.minimum(x, end - 1e-3)
    x[3] = end + 1.0
    test = anderson_darling(fit, x)
    assert test.statistic == math.inf and test.p_value == 0.0 and test.outside == 1
    assert test.rejected and "outside the fitted GEV's support" in test.conclusion
    back = ADTest.from_dict(json.loads(json.dumps(test.to_dict())))
    assert back == test


def test_ad_round_trip(fit):
    test = anderson_darling(fit, np.asarray(gev_sample(jax.random.key(8), *TRUE, (25,))))
    assert ADTest.from_dict(json.loads(json.dumps(test.to_dict()))) == test


@pytest.mark.parametrize(
    ("heldout", "match"),
    [
        (np.array([1.0, 2.0, np.nan, 0.5, 1.5, 0.7]), "finite; 1 of 6 values are NaN"),
        (np.array([1.0, np.inf, 0.5, 1.5, 0.7]), "first at index 1"),
        (np.ones((3, 4)), "1-D"),
        (np.array([1.0, 2.0, 3.0]), "at least 5"),
        (np.array(["a"] * 6), "numeric"),
    ],
)
def test_ad_rejects_bad_heldout(fit, heldout, match):
    with pytest.raises(ValueError, match=match):
        anderson_darling(fit, heldout)


def test_ad_rejects_bad_alpha(fit, maxima):
    with pytest.raises(ValueError, match="alpha"):
        anderson_darling(fit, maxima, alpha=1.5)


# --------------------------------------------------------------------------------------------
# Block-size stability
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("xi", [-0.3, 0.0, 1e-9, 0.25])
def test_doubled_parameters_are_the_law_of_the_pair_maximum(xi):
    mu, sigma = 1.5, 0.7
    with jax.enable_x64(True):
        params = tuple(
            float(v) for v in _doubled(jnp.asarray(mu), jnp.asarray(sigma), jnp.asarray(xi))
        )
    one, two = genextreme((mu, sigma, xi)), genextreme(params)
    x = one.ppf(np.linspace(0.01, 0.99, 25))
    np.testing.assert_allclose(two.cdf(x), one.cdf(x) ** 2, rtol=1e-10)
    assert params[2] == xi
    if xi == 0.0:
        assert params == pytest.approx((mu + sigma * math.log(2.0), sigma, 0.0))


def test_stability_on_one_gev_sample(maxima):
    s = block_size_stability(maxima)
    assert s.stable and s.warnings == () and s.n == N and s.merged == N // 2
    xi_row, q_row = s.rows
    assert (xi_row.name, q_row.name) == ("xi", "quantile")
    fit1 = fit_gev(maxima)
    fit2 = fit_gev(maxima.reshape(-1, 2).max(axis=1))
    assert s.params == (fit1.mu, fit1.sigma, fit1.xi)
    assert s.merged_params == (fit2.mu, fit2.sigma, fit2.xi)
    # the 2n quantile predicted from the n fit is its sqrt(content) quantile
    assert q_row.predicted == pytest.approx(float(fit1.quantile(math.sqrt(0.97))), rel=1e-12)
    assert q_row.predicted == pytest.approx(genextreme(s.predicted_params).ppf(0.97), rel=1e-10)
    assert q_row.observed == pytest.approx(float(fit2.quantile(0.97)), rel=1e-12)
    assert xi_row.predicted == fit1.xi and xi_row.observed == fit2.xi
    for row in s.rows:
        assert row.difference == pytest.approx(row.observed - row.predicted)
        assert row.predicted_interval[0] < row.predicted < row.predicted_interval[1]
        assert row.observed_interval[0] < row.observed < row.observed_interval[1]
        assert row.se > 0 and row.agree
    assert Stability.from_dict(json.loads(json.dumps(s.to_dict()))) == s


def test_stability_drops_an_odd_last_maximum(maxima):
    odd = np.append(maxima, 5.0)
    assert block_size_stability(odd) == block_size_stability(maxima)


def _flags(samples):
    return sum(not block_size_stability(x).stable for x in samples)


@pytest.mark.slow
def test_stability_flags_small_blocks_and_not_gev_maxima():
    reps, rate = 50, 1 - 0.97
    # the largest flag count that Binomial(reps, 1 - confidence) reaches with chance 1e-3
    limit = scipy.stats.binom.ppf(0.999, reps, rate)
    gev = np.asarray(gev_sample(jax.random.key(20), *TRUE, (reps, N)))
    null_flags = _flags(gev)
    assert null_flags <= limit  # a false warning at most at about the nominal rate
    # maxima of 2 draws of a Student t with 3 degrees of freedom: far from the GEV
    t3 = np.random.default_rng(21).standard_t(3, size=(reps, N, 2)).max(axis=2)
    small_flags = _flags(t3)
    assert small_flags > limit and small_flags > 4 * max(null_flags, 1)
    flagged = next(s for s in map(block_size_stability, t3) if not s.stable)
    assert "block size may be too small for the GEV" in flagged.warnings[0]


@pytest.mark.parametrize(
    ("maxima", "match"),
    [
        (np.arange(19.0), "at least 20 block maxima to merge"),
        (np.append(np.arange(30.0), np.nan), "NaN or inf"),
        (np.ones((20, 2)), "1-D"),
    ],
)
def test_stability_rejects_bad_maxima(maxima, match):
    with pytest.raises(ValueError, match=match):
        block_size_stability(maxima)


def test_stability_rejects_bad_levels(maxima):
    with pytest.raises(ValueError, match="content"):
        block_size_stability(maxima, content=1.0)
    with pytest.raises(ValueError, match="confidence"):
        block_size_stability(maxima, confidence=0.0)
