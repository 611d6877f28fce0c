"""GEV density, fitting and bounds against scipy, published fits and known truths."""

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
import scipy.stats
from jax.test_util import check_grads

from assay.certify.gev import GEVFit, fit_gev, order_statistic_index
from assay.certify.gev_distribution import (
    gev_cdf,
    gev_endpoint,
    gev_logpdf,
    gev_quantile,
    gev_sample,
)

DATA = Path(__file__).parent.parent / "data"
XIS = [-0.5, -1e-9, 0.0, 1e-9, 0.3]


def _column(name: str, index: int) -> np.ndarray:
    return np.genfromtxt(DATA / name, delimiter=",", skip_header=1, ndmin=2)[:, index]


@pytest.fixture(scope="module")
def portpirie() -> np.ndarray:
    return _column("portpirie.csv", 1)


@pytest.fixture(scope="module")
def portpirie_fit(portpirie) -> GEVFit:
    return fit_gev(portpirie)


# ------------------------------------------------------------------ density


@pytest.mark.parametrize("xi", XIS)
def test_density_matches_scipy(xi):
    mu, sigma = 0.5, 2.0
    x = np.linspace(-12.0, 25.0, 301)
    ref_lp = scipy.stats.genextreme.logpdf(x, -xi, loc=mu, scale=sigma)
    ref_cdf = scipy.stats.genextreme.cdf(x, -xi, loc=mu, scale=sigma)
    lp = np.asarray(gev_logpdf(x, mu, sigma, xi))
    cdf = np.asarray(gev_cdf(x, mu, sigma, xi))
    assert not np.any(np.isnan(lp)) and not np.any(np.isnan(cdf))
    finite = np.isfinite(ref_lp)
    np.testing.assert_allclose(lp[finite], ref_lp[finite], rtol=1e-9, atol=1e-12)
    assert np.all(lp[~finite] == -np.inf)
    np.testing.assert_allclose(cdf, ref_cdf, rtol=1e-9, atol=1e-14)
    p = np.linspace(0.001, 0.999, 99)
    q = np.asarray(gev_quantile(p, mu, sigma, xi))
    np.testing.assert_allclose(q, scipy.stats.genextreme.ppf(p, -xi, loc=mu, scale=sigma), 1e-9)
    # Round trip inside the support.
    np.testing.assert_allclose(np.asarray(gev_cdf(q, mu, sigma, xi)), p, rtol=1e-10)


@pytest.mark.parametrize("xi", [-0.5, -0.2, 0.3])
def test_support_boundary(xi):
    mu, sigma = 1.0, 2.0
    edge = mu - sigma / xi
    beyond = edge + (1.0 if xi < 0 else -1.0) * np.array([0.0, 1e-12, 1.0, 1e6])
    lp = np.asarray(gev_logpdf(beyond, mu, sigma, xi))
    cdf = np.asarray(gev_cdf(beyond, mu, sigma, xi))
    assert np.all(lp == -np.inf)
    assert np.all(cdf == (1.0 if xi < 0 else 0.0))
    np.testing.assert_allclose(cdf, scipy.stats.genextreme.cdf(beyond, -xi, mu, sigma))
    # p = 1 (xi < 0) or p = 0 (xi > 0) is the end point.
    end_p = 1.0 if xi < 0 else 0.0
    assert float(gev_quantile(end_p, mu, sigma, xi)) == pytest.approx(edge, rel=1e-14)
    assert float(gev_endpoint(mu, sigma, xi)) == (pytest.approx(edge) if xi < 0 else math.inf)


def test_quantile_ends_gumbel():
    assert float(gev_quantile(1.0, 0.0, 1.0, 0.0)) == math.inf
    assert float(gev_quantile(0.0, 0.0, 1.0, 0.0)) == -math.inf
    assert float(gev_quantile(1.0, 0.0, 1.0, 0.2)) == math.inf
    assert float(gev_quantile(0.0, 0.0, 1.0, -0.2)) == -math.inf


def test_gradients_finite_and_continuous_through_zero():
    def f(params):
        mu, sigma, xi = params
        x = jnp.array([-3.0, -0.5, 0.0, 1.0, 4.0])
        return (
            jnp.sum(gev_logpdf(x, mu, sigma, xi))
            + jnp.sum(gev_cdf(x, mu, sigma, xi))
            + gev_quantile(0.97, mu, sigma, xi)
        )

    grad = jax.grad(f)
    gs = {xi: np.asarray(grad(jnp.array([0.2, 1.3, xi]))) for xi in [-1e-6, -1e-9, 0.0, 1e-9, 1e-6]}
    for g in gs.values():
        assert np.all(np.isfinite(g))
    # Continuity: across 2e-6 in xi the gradient moves by 2e-6 x (second derivative, here a few
    # hundred at most for these points), so well under 5e-3; a jump at the seam would be O(1).
    np.testing.assert_allclose(gs[-1e-6], gs[1e-6], atol=5e-3)
    np.testing.assert_allclose(gs[0.0], gs[1e-9], atol=1e-7)
    np.testing.assert_allclose(gs[0.0], gs[-1e-9], atol=1e-7)
    # Against finite differences, at the series/log1p seam and at xi = 0.
    check_grads(f, (jnp.array([0.2, 1.3, 0.0]),), order=1, modes=["rev"], eps=1e-5)
    check_grads(f, (jnp.array([0.2, 1.3, 3e-4]),), order=1, modes=["rev"], eps=1e-5)


def test_sample_matches_distribution():
    x = np.asarray(gev_sample(jax.random.key(3), 1.0, 2.0, -0.3, (4000,)))
    # KS at n = 4000: a fixed seed, p-value well above 0.01 when the sampler is right.
    assert scipy.stats.kstest(x, scipy.stats.genextreme(0.3, 1.0, 2.0).cdf).pvalue > 0.01
    assert x.max() <= float(gev_endpoint(1.0, 2.0, -0.3))


# ------------------------------------------------------------------ maximum likelihood


def test_portpirie_mle(portpirie, portpirie_fit):
    f = portpirie_fit
    # Published (ismev): (3.87475, 0.198041, -0.0500877). The published xi is 4e-4 away from the
    # exact optimum (an independent Nelder-Mead run below agrees with us to 1e-7), so mu and
    # sigma are held to 1e-4 and xi to 1e-3 relative.
    assert f.mu == pytest.approx(3.87475, rel=1e-4)
    assert f.sigma == pytest.approx(0.198041, rel=1e-4)
    assert f.xi == pytest.approx(-0.0500877, rel=1e-3)
    assert f.se_mu == pytest.approx(0.027932, rel=0.01)
    assert f.se_sigma == pytest.approx(0.020246, rel=0.01)
    assert f.se_xi == pytest.approx(0.098256, rel=0.01)
    assert f.nll == pytest.approx(-4.339058, abs=2e-6)
    assert f.quantile(1 - 1 / 10) == pytest.approx(4.30, abs=0.005)
    assert f.quantile(1 - 1 / 100) == pytest.approx(4.69, abs=0.005)
    assert f.warnings == ()

    def nll(p):
        return -scipy.stats.genextreme.logpdf(portpirie, -p[2], p[0], p[1]).sum()

    ref = scipy.optimize.minimize(
        nll, [3.8, 0.25, 0.0], method="Nelder-Mead", options={"xatol": 1e-12, "fatol": 1e-14}
    )
    np.testing.assert_allclose([f.mu, f.sigma, f.xi], ref.x, rtol=1e-5)


@pytest.mark.parametrize(
    ("name", "col", "sign", "expected", "se", "rtol"),
    [
        # Published to 2 significant figures.
        ("glass.csv", 0, -1.0, (-1.64, 0.27, -0.084), None, 0.02),
        ("fremantle.csv", 1, 1.0, (1.482, 0.141, -0.217), (0.0167, 0.0115, 0.0638), 0.005),
        ("venice.csv", 1, 1.0, (111.099, 17.175, -0.077), (2.628, 1.803, 0.074), 0.01),
    ],
)
def test_published_fits(name, col, sign, expected, se, rtol):
    data = sign * _column(name, col)
    f = fit_gev(data)
    np.testing.assert_allclose([f.mu, f.sigma, f.xi], expected, rtol=rtol)
    if se is not None:
        np.testing.assert_allclose([f.se_mu, f.se_sigma, f.se_xi], se, rtol=0.01)
    if name == "venice.csv":
        assert -f.nll == pytest.approx(-222.715, abs=1e-3)


def test_agv_maxima_against_scipy():
    data = _column("architect_agv_worst_case_block_maxima.csv", 1)
    f = fit_gev(data)
    np.testing.assert_allclose(
        [f.mu, f.sigma, f.xi], (0.1737, 0.00851, 0.015), rtol=0.01, atol=1e-3
    )
    c, loc, scale = scipy.stats.genextreme.fit(data)
    np.testing.assert_allclose([f.mu, f.sigma], [loc, scale], rtol=2e-4)
    assert f.xi == pytest.approx(-c, abs=1e-3)
    # Ours is at least as good a maximum as scipy's.
    assert f.nll <= -scipy.stats.genextreme.logpdf(data, c, loc, scale).sum() + 1e-9
    # The paper's 97% level of xi was 0.059 (Bayesian); the MLE-based level is close.
    assert f.level_params(0.97)[2] == pytest.approx(0.059, abs=0.01)


@pytest.mark.parametrize("xi", [-0.3, 0.0, 0.2])
def test_recovers_known_parameters(xi):
    x = np.asarray(gev_sample(jax.random.key(11), 5.0, 0.7, xi, (2000,)))
    f = fit_gev(x)
    # Within 4 standard errors each (fixed seed; for a correct fitter a miss has prob. < 2e-4).
    assert abs(f.mu - 5.0) < 4 * f.se_mu
    assert abs(f.sigma - 0.7) < 4 * f.se_sigma
    assert abs(f.xi - xi) < 4 * f.se_xi
    c, loc, scale = scipy.stats.genextreme.fit(x)
    assert f.nll <= -scipy.stats.genextreme.logpdf(x, c, loc, scale).sum() + 1e-8


def test_fitting_leaves_global_x64_alone(portpirie):
    before = jax.config.jax_enable_x64
    fit_gev(portpirie)
    assert jax.config.jax_enable_x64 == before


# ------------------------------------------------------------------ bounds


def test_order_rule_matches_binomial(portpirie_fit):
    assert order_statistic_index(65, 0.97, 0.97) is None  # 0.97^65 = 0.138 > 0.03
    assert portpirie_fit.bound(0.97, 0.97, "order") is None
    for n, content, conf in [(200, 0.97, 0.97), (1000, 0.97, 0.97), (100, 0.9, 0.95)]:
        k = order_statistic_index(n, content, conf)
        assert k is not None
        # P(X_(k) >= q_content) = P(Binomial(n, content) <= k - 1), direct sum.
        pmf = [math.comb(n, j) * content**j * (1 - content) ** (n - j) for j in range(n + 1)]
        assert sum(pmf[:k]) >= conf > sum(pmf[: k - 1])
    # Small case with the bound present: 20 maxima, content 0.8, confidence 0.9.
    data = np.arange(20.0) + 0.5
    f = fit_gev(data)
    k = order_statistic_index(20, 0.8, 0.9)
    assert k == 19
    assert f.bound(0.8, 0.9, "order") == np.sort(data)[k - 1]


def test_bounds_definitions(portpirie_fit):
    f = portpirie_fit
    q = float(f.quantile(0.97))
    coherent = f.bound(0.97, 0.97)
    assert coherent is not None and coherent > q
    # Profile one-sided limit is where the profile deviance reaches chi2_1(0.94): it lies inside
    # the two-sided 95% profile interval's upper end (chi2_1(0.95)) and above the point estimate.
    lo, hi = f.profile_interval("quantile", content=0.97, level=0.95)
    assert lo < q < coherent < hi
    mu, sigma, xi = f.level_params(0.97)
    z = scipy.stats.norm.ppf(0.97)
    np.testing.assert_allclose(
        [mu, sigma, xi], [f.mu + z * f.se_mu, f.sigma + z * f.se_sigma, f.xi + z * f.se_xi]
    )
    paper = f.bound(0.97, 0.97, "paper")
    expected = (
        mu - sigma / xi if xi < 0 else scipy.stats.genextreme.ppf(0.97, -xi, loc=mu, scale=sigma)
    )
    assert paper == pytest.approx(expected, rel=1e-10)


@pytest.mark.slow
def test_profile_interval_against_delta_method_on_large_sample():
    # With 3000 maxima the profile interval is close to the Wald interval (asymptotic
    # equivalence): agreement to 10% of the half-width.
    x = np.asarray(gev_sample(jax.random.key(5), 0.0, 1.0, -0.1, (3000,)))
    f = fit_gev(x)
    lo, hi = f.profile_interval("quantile", content=0.9, level=0.95)
    q = float(f.quantile(0.9))
    # Delta method: gradient of the quantile in (mu, sigma, xi) times the covariance.
    grad = np.asarray(
        jax.grad(lambda p: gev_quantile(0.9, p[0], p[1], p[2]))(jnp.array([f.mu, f.sigma, f.xi]))
    )
    half = 1.959964 * math.sqrt(grad @ f.cov @ grad)
    assert lo == pytest.approx(q - half, abs=0.1 * half)
    assert hi == pytest.approx(q + half, abs=0.1 * half)


@pytest.mark.slow
def test_endpoint_bounds():
    heavy = np.asarray(gev_sample(jax.random.key(2), 0.0, 1.0, 0.3, (300,)))
    fh = fit_gev(heavy)
    assert fh.xi > 0.1
    assert fh.endpoint_bound(0.97) == math.inf
    assert fh.bound(1.0, 0.97, "paper") == math.inf
    bounded = np.asarray(gev_sample(jax.random.key(2), 0.0, 1.0, -0.4, (500,)))
    fb = fit_gev(bounded)
    e = fb.endpoint_bound(0.97)
    true_end = 2.5
    assert bounded.max() < e < math.inf
    assert float(gev_endpoint(fb.mu, fb.sigma, fb.xi)) < e
    # At this sample size the bound is near the truth (within 2 sigma of the scale).
    assert abs(e - true_end) < 2.0
    assert fb.prob_bounded() > 0.97


def test_bound_rejects_bad_arguments(portpirie_fit):
    with pytest.raises(ValueError, match="rule"):
        portpirie_fit.bound(rule="magic")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="content"):
        portpirie_fit.bound(content=1.5)
    with pytest.raises(ValueError, match="confidence"):
        portpirie_fit.bound(confidence=1.0)
    with pytest.raises(ValueError, match="level"):
        portpirie_fit.level_params(0.0)


def test_round_trip(portpirie_fit):
    d = json.loads(json.dumps(portpirie_fit.to_dict()))
    back = GEVFit.from_dict(d)
    assert back.to_dict() == portpirie_fit.to_dict()
    assert back.bound(rule="paper") == portpirie_fit.bound(rule="paper")


# ------------------------------------------------------------------ Bayes


@pytest.mark.slow
def test_bayes_portpirie(portpirie, portpirie_fit):
    f = fit_gev(portpirie, "bayes", key=jax.random.key(0))
    m = portpirie_fit
    for name in ("mu", "sigma", "xi"):
        assert abs(getattr(f, name) - getattr(m, name)) < getattr(m, "se_" + name)
        assert f.samples is not None and f.samples[name].shape == (8000,)
    # Posterior sd and Hessian SE agree to within 25% at n = 65 (weak prior).
    np.testing.assert_allclose(
        [f.se_mu, f.se_sigma, f.se_xi], [m.se_mu, m.se_sigma, m.se_xi], rtol=0.25
    )
    assert f.diagnostics["r_hat_max"] < 1.01
    assert f.warnings == ()
    assert 0.3 < f.prob_bounded() < 0.9
    coherent = f.bound(0.97, 0.97)
    assert coherent is not None and coherent > f.quantile(0.97)
    draws = np.asarray(gev_quantile(0.97, f.samples["mu"], f.samples["sigma"], f.samples["xi"]))
    assert coherent == pytest.approx(np.quantile(draws, 0.97), rel=1e-12)
    assert f.level_params(0.97)[2] == pytest.approx(np.quantile(f.samples["xi"], 0.97))
    back = GEVFit.from_dict(json.loads(json.dumps(f.to_dict())))
    assert back.bound(0.97, 0.97) == coherent
    with pytest.raises(ValueError, match="maximum-likelihood"):
        f.profile_interval()


@pytest.mark.slow
def test_bayes_bad_settings_warn(portpirie):
    f = fit_gev(portpirie, "bayes", key=jax.random.key(0), warmup=5, draws=20)
    assert len(f.warnings) >= 1


# ------------------------------------------------------------------ validation


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (np.arange(9.0), "at least 10"),
        (np.r_[np.arange(20.0), np.nan], "finite"),
        (np.full(20, 3.0), "constant"),
        (np.ones((5, 4)), "1-D"),
        (np.array(["a"] * 12), "numeric"),
    ],
)
def test_bad_data(data, match):
    with pytest.raises(ValueError, match=match):
        fit_gev(data)


def test_bad_method_and_missing_key(portpirie):
    with pytest.raises(ValueError, match="method"):
        fit_gev(portpirie, "moments")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="key"):
        fit_gev(portpirie, "bayes")
