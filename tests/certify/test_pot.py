"""Peaks over threshold: GPD pieces, exact top order statistics, fits, bounds and coverage.

References are independent of the module: scipy.stats.genpareto, closed-form parents whose
tails are exactly GPD (Pareto, Beta(1, 3)), brute-force sorting, a profile likelihood written
again with SciPy, and the delta-method limit.
"""

import dataclasses
import json
import math

import jax
import numpy as np
import pytest
import scipy.optimize
import scipy.special
import scipy.stats
from matplotlib.figure import Figure

from assay.certify import pot_gpd
from assay.certify.pot import (
    POTFit,
    fit_pot,
    gpd_logpdf,
    gpd_survival,
    top_order_statistics,
)
from assay.report.pot_figures import plot_pot_tail, plot_threshold_stability


def pareto(alpha):
    """Pareto(alpha) on x >= 1: above u the excesses are GPD(sigma = u / alpha, xi = 1 / alpha)."""
    return lambda s: s ** (-1.0 / alpha)


def beta13(s):
    """Beta(1, 3), F(x) = 1 - (1 - x)^3: above u, GPD(sigma = (1 - u) / 3, xi = -1/3)."""
    return 1.0 - s ** (1.0 / 3.0)


def exponential(s):
    return -np.log(s)


def normal(s):
    return -scipy.special.ndtri(s)


def block_max_quantile(tail_quantile, content, n):
    """True ``content`` quantile of the maximum of n runs: F^{-1}(content^(1/n))."""
    return float(tail_quantile(np.asarray(-math.expm1(math.log(content) / n))))


def draw(tail_quantile, seed=0, blocks=200, block_size=100, k=16):
    return top_order_statistics(
        jax.random.key(seed),
        blocks=blocks,
        block_size=block_size,
        k=k,
        tail_quantile=tail_quantile,
    )


@pytest.fixture(scope="module")
def pareto_fit():
    return fit_pot(draw(pareto(4.0)), block_size=100)


# ------------------------------------------------------------------ GPD pieces


@pytest.mark.parametrize("xi", [-1.0, -0.6, -0.2, -1e-9, 0.0, 1e-9, 0.3, 1.5])
def test_gpd_matches_scipy(xi):
    sigma = 1.7
    y = np.linspace(-1.0, 12.0, 261)
    ref_lp = scipy.stats.genpareto.logpdf(y, xi, scale=sigma)
    ref_sf = scipy.stats.genpareto.sf(y, xi, scale=sigma)
    lp = np.asarray(gpd_logpdf(y, sigma, xi))
    sf = np.asarray(gpd_survival(y, sigma, xi))
    assert not np.any(np.isnan(lp)) and not np.any(np.isnan(sf))
    finite = np.isfinite(ref_lp)
    np.testing.assert_allclose(lp[finite], ref_lp[finite], rtol=1e-10, atol=1e-13)
    assert np.all(lp[~finite] == -np.inf)
    np.testing.assert_allclose(sf, ref_sf, rtol=1e-10, atol=1e-15)


def test_exponential_limit_is_continuous(pareto_fit):
    y = np.linspace(0.0, 20.0, 101)
    sigma = 2.0
    exp_lp = -math.log(sigma) - y / sigma
    exp_sf = np.exp(-y / sigma)
    zero = dataclasses.replace(pareto_fit, xi=0.0)
    # x_c at xi = 0: u + sigma log(zeta / p_c), p_c = 1 - content^(1 / n).
    p_c = -math.expm1(math.log(0.97) / zero.block_size)
    q0 = zero.threshold + zero.sigma * math.log(zero.zeta / p_c)
    assert zero.quantile(0.97) == pytest.approx(q0, rel=1e-13)
    for xi in (-1e-12, 1e-12, -1e-8, 1e-8, -1e-5, 1e-5):
        # First-order Taylor terms in xi: d/dxi log f = z^2/2 - z, d/dxi S = S z^2/2
        # (z = y / sigma <= 10), so the gap is at most |xi| (50 + 10) = 60 |xi| plus rounding.
        tol = 60.0 * abs(xi) + 1e-12
        np.testing.assert_allclose(np.asarray(gpd_logpdf(y, sigma, xi)), exp_lp, atol=tol)
        np.testing.assert_allclose(np.asarray(gpd_survival(y, sigma, xi)), exp_sf, atol=tol)
        q = dataclasses.replace(pareto_fit, xi=xi).quantile(0.97)
        g = math.log(zero.zeta / p_c)
        # d/dxi of sigma expm1(xi g) / xi at 0 is sigma g^2 / 2.
        assert q == pytest.approx(q0, abs=zero.sigma * g**2 * abs(xi) + 1e-12 * q0)


@pytest.mark.parametrize("n", [1, 100, 10**6])
def test_block_quantile_formula_exact_for_pareto(pareto_fit, n):
    # Pareto(3) above u = 2: zeta = 2^-3, sigma = 2/3, xi = 1/3, so the model is the parent and
    # its block-maximum quantile is F^{-1}(content^(1/n)) exactly.
    model = dataclasses.replace(
        pareto_fit, threshold=2.0, zeta=0.125, sigma=2.0 / 3.0, xi=1.0 / 3.0, block_size=n
    )
    content = 0.999 if n == 1 else 0.97  # n = 1: the quantile must lie above u
    q = model.quantile(content)
    assert q == pytest.approx(block_max_quantile(pareto(3.0), content, n), rel=1e-11)
    # The defining equation n log(1 - zeta S(x_c)) = log(content).
    assert n * math.log1p(-float(model.survival(q))) == pytest.approx(math.log(content), rel=1e-9)


def test_block_quantile_formula_against_brute_force(pareto_fit):
    # 20,000 simulated blocks of 50 Pareto(3) runs: the fraction of maxima at or below x_c is
    # Binomial(20000, 0.97) / 20000, standard error 0.0012; 4 standard errors.
    model = dataclasses.replace(
        pareto_fit, threshold=2.0, zeta=0.125, sigma=2.0 / 3.0, xi=1.0 / 3.0, block_size=50
    )
    q = model.quantile(0.97)
    rng = np.random.default_rng(7)
    maxima = (rng.pareto(3.0, size=(20_000, 50)) + 1.0).max(axis=1)
    assert abs(np.mean(maxima <= q) - 0.97) < 4 * math.sqrt(0.97 * 0.03 / 20_000)


# ------------------------------------------------------------------ exact top order statistics


def test_top_order_statistics_match_sorted_blocks():
    # Rényi draws against sorting 4,000 simulated blocks of 40 exponential runs: two-sample KS
    # tests of each of the 8 ranks, the top gap and the sum of the top 8 (joint structure).
    # Ten tests at level 1e-4 each: a correct sampler fails with probability <= 1e-3.
    blocks, n, k = 4000, 40, 8
    top = top_order_statistics(
        jax.random.key(1), blocks=blocks, block_size=n, k=k, tail_quantile=exponential
    )
    assert top.shape == (blocks, k) and top.dtype == np.float64
    assert np.all(np.diff(top, axis=1) <= 0)
    rng = np.random.default_rng(2)
    brute = -np.sort(-rng.exponential(size=(blocks, n)), axis=1)[:, :k]
    stats = [top[:, j] for j in range(k)] + [top[:, 0] - top[:, 1], top.sum(axis=1)]
    refs = [brute[:, j] for j in range(k)] + [brute[:, 0] - brute[:, 1], brute.sum(axis=1)]
    for a, b in zip(stats, refs, strict=True):
        assert scipy.stats.ks_2samp(a, b).pvalue > 1e-4


@pytest.mark.parametrize("n", [1000, 10**9])
def test_top_value_follows_block_maximum_law(n):
    # The top value's CDF is F(x)^n = exp(n log1p(-exp(-x))) for the exponential parent,
    # evaluated stably; one KS test at level 1e-3. For n = 1e9 a draw through U^(1/n) and
    # 1 - U would lose every digit of the survival probability.
    top = top_order_statistics(
        jax.random.key(3), blocks=3000, block_size=n, k=4, tail_quantile=exponential
    )

    def cdf(x):
        return np.exp(n * np.log1p(-np.exp(-x)))

    assert scipy.stats.kstest(top[:, 0], cdf).pvalue > 1e-3


def test_top_order_statistics_blocks_do_not_depend_on_count():
    key = jax.random.key(4)
    few = top_order_statistics(key, blocks=3, block_size=50, k=5, tail_quantile=exponential)
    many = top_order_statistics(key, blocks=9, block_size=50, k=5, tail_quantile=exponential)
    np.testing.assert_array_equal(few, many[:3])
    with pytest.raises(ValueError, match="k = 6 exceeds block_size = 5"):
        top_order_statistics(key, blocks=3, block_size=5, k=6, tail_quantile=exponential)
    with pytest.raises(ValueError, match="blocks must be a positive integer"):
        top_order_statistics(key, blocks=0, block_size=5, k=2, tail_quantile=exponential)
    with pytest.raises(ValueError, match="vectorized"):
        top_order_statistics(key, blocks=3, block_size=5, k=2, tail_quantile=lambda s: 1.0)


# ------------------------------------------------------------------ fitting


@pytest.mark.parametrize(
    ("tail", "u", "sigma", "xi", "zeta"),
    [
        (pareto(4.0), 2.5, 2.5 / 4.0, 0.25, 2.5**-4.0),
        (beta13, 0.8, 0.2 / 3.0, -1.0 / 3.0, 0.2**3),
    ],
    ids=["pareto", "beta"],
)
def test_recovers_known_gpd_parameters(tail, u, sigma, xi, zeta):
    top = draw(tail, seed=5)
    fit = fit_pot(top, block_size=100, threshold=u)
    assert fit.threshold_choice == "given" and fit.regular and fit.warnings == ()
    # Estimates within 4 standard errors of the truth (a two-sided 6e-5 event each).
    assert abs(fit.xi - xi) < 4 * fit.se_xi
    assert abs(fit.sigma - sigma) < 4 * fit.se_sigma
    assert abs(fit.zeta - zeta) < 4 * fit.se_zeta
    assert fit.zeta == fit.exceedances / (200 * 100)
    # The same maximum as SciPy's independent GPD fit (ours at least as high a likelihood).
    c, _, scale = scipy.stats.genpareto.fit(fit.excesses, floc=0.0)
    ours = -scipy.stats.genpareto.logpdf(fit.excesses, fit.xi, scale=fit.sigma).sum()
    theirs = -scipy.stats.genpareto.logpdf(fit.excesses, c, scale=scale).sum()
    assert ours <= theirs + 1e-8
    # SciPy's simplex stops earlier; the two agree to a hundredth of a standard error.
    assert abs(fit.xi - c) < 0.01 * fit.se_xi
    assert abs(fit.sigma - scale) < 0.01 * fit.se_sigma


def test_standard_errors_match_finite_difference_information():
    fit = fit_pot(draw(pareto(4.0), seed=6), block_size=100, threshold=2.5)

    def nll(p):
        return -scipy.stats.genpareto.logpdf(fit.excesses, p[1], scale=p[0]).sum()

    # Central second differences with step h: error O(h^2) ~ 1e-8 relative.
    p0, h = np.array([fit.sigma, fit.xi]), 1e-4
    hess = np.empty((2, 2))
    for i in range(2):
        for j in range(2):
            ei, ej = np.eye(2)[i] * h, np.eye(2)[j] * h
            hess[i, j] = (
                nll(p0 + ei + ej) - nll(p0 + ei - ej) - nll(p0 - ei + ej) + nll(p0 - ei - ej)
            ) / (4 * h * h)
    np.testing.assert_allclose(fit.cov, np.linalg.inv(hess), rtol=1e-4)


def _check_stability_rule(fit):
    """The table's structure, and the selection rule written again from its description."""
    table = fit.stability
    assert fit.threshold_choice == "automatic" and table.chosen is not None
    assert np.all(np.diff(table.threshold) > 0) and np.all(np.diff(table.exceedances) < 0)
    assert table.threshold[0] >= fit.u_min
    assert table.exceedances[0] <= fit.n ** (2 / 3) and 40 <= table.exceedances[-1] <= 60
    assert fit.threshold == table.threshold[table.chosen]
    assert fit.exceedances == table.exceedances[table.chosen]
    assert fit.xi == table.xi[table.chosen]
    np.testing.assert_allclose(table.sigma_star, (table.sigma_star_low + table.sigma_star_high) / 2)
    z = scipy.stats.norm.ppf(0.5 + table.confidence / 2)
    np.testing.assert_allclose(table.xi_high - table.xi, z * table.se_xi)
    # Bonferroni over the m - 1 comparisons with higher regular candidates: the chosen shape
    # lies in every higher interval at that level, and every lower candidate misses one.
    regular = np.flatnonzero(table.regular)
    z_rule = scipy.stats.norm.ppf(1 - (1 - table.confidence) / (2 * (regular.size - 1)))
    assert f"z = {z_rule:.3g}" in table.rule and "Bonferroni" in table.rule

    def consistent(j):
        higher = regular[regular > j]
        return np.all(np.abs(table.xi[higher] - table.xi[j]) <= z_rule * table.se_xi[higher])

    assert consistent(table.chosen)
    assert not any(consistent(j) for j in regular[regular < table.chosen])


def test_automatic_threshold_follows_the_stability_rule(pareto_fit):
    _check_stability_rule(pareto_fit)


def test_stability_rule_moves_above_a_tail_break():
    # GPD(1, 0.5) runs below survival 0.01 and a GPD tail with xi = -0.3 above it (continuous
    # density): the lowest candidates mix the two shapes, and their estimates disagree with the
    # higher ones by several standard errors, so the rule must leave them (it did for each of
    # ten seeds tried while writing this test; seed 0 is the one kept).
    s0, xi_body, xi_tail = 0.01, 0.5, -0.3
    x0, sigma_tail = np.expm1(-xi_body * math.log(s0)) / xi_body, s0**-xi_body

    def tail(s):
        with np.errstate(divide="ignore", invalid="ignore"):
            upper = x0 + sigma_tail * np.expm1(-xi_tail * np.log(s / s0)) / xi_tail
        return np.where(s > s0, np.expm1(-xi_body * np.log(s)) / xi_body, upper)

    fit = fit_pot(draw(tail, seed=0), block_size=100)
    _check_stability_rule(fit)
    assert fit.stability.chosen > 0
    assert fit.xi < fit.stability.xi[0]  # towards the lighter tail above the break


def test_bounded_tail_end_point_is_an_extrapolation():
    top = draw(beta13, seed=8, block_size=1000)
    fit = fit_pot(top, block_size=1000)
    assert fit.xi < 0 and fit.endpoint == pytest.approx(fit.threshold - fit.sigma / fit.xi)
    assert fit.endpoint > top.max()
    assert math.isinf(fit_pot(draw(pareto(2.0)), block_size=100).endpoint)


def test_irregular_fit_is_flagged():
    # Uniform runs capped at 0.995: an atom at the top end; the GPD shape runs to its limit -1.
    top = np.minimum(draw(lambda s: 1.0 - s, seed=0), 0.995)
    fit = fit_pot(top, block_size=100)
    assert not fit.regular
    assert any("search limit" in w for w in fit.warnings)
    assert math.isnan(fit.se_xi)
    bound = fit.bound()
    assert not bound.regular and bound.warnings == fit.warnings


def test_compiles_once_per_bucket():
    fit_pot(draw(exponential, seed=10), block_size=100).bound()
    sizes = (pot_gpd._gpd_vg._cache_size(), pot_gpd._profile_vg._cache_size())
    fit_pot(draw(exponential, seed=11), block_size=100).bound()
    fit_pot(draw(exponential, seed=11), block_size=100).bound()
    assert pot_gpd._gpd_vg._cache_size() == sizes[0]
    assert pot_gpd._profile_vg._cache_size() == sizes[1]


# ------------------------------------------------------------------ bound


def _reference_profile_deviance(fit, q, content):
    """2 (min nll | x_c = q  -  min nll) with SciPy's GPD and binomial, by Nelder-Mead."""
    y, n_u, n = fit.excesses, fit.exceedances, fit.n
    p_c = -math.expm1(math.log(content) / fit.block_size)

    def nll(zeta, sigma, xi):
        lp = scipy.stats.genpareto.logpdf(y, xi, scale=sigma).sum()
        return -(scipy.stats.binom.logpmf(n_u, n, zeta) + lp)

    def given_q(v):
        zeta, xi = v
        if not (p_c < zeta < 1.0):
            return 1e30
        g = math.log(zeta / p_c)
        sigma = (q - fit.threshold) * xi / math.expm1(xi * g)
        value = nll(zeta, sigma, xi)
        return value if math.isfinite(value) else 1e30

    c, _, scale = scipy.stats.genpareto.fit(y, floc=0.0)
    best = min(nll(n_u / n, scale, c), nll(fit.zeta, fit.sigma, fit.xi))
    options = {"xatol": 1e-11, "fatol": 1e-11, "maxiter": 5000}
    starts = ([fit.zeta, fit.xi], [1.2 * fit.zeta, fit.xi + 0.05], [0.9 * fit.zeta, fit.xi - 0.05])
    prof = min(
        scipy.optimize.minimize(given_q, s, method="Nelder-Mead", options=options).fun
        for s in starts
    )
    return 2.0 * (prof - best)


def test_bound_is_the_profile_likelihood_limit():
    fit = fit_pot(draw(pareto(4.0), seed=3), block_size=100, threshold=3.5)
    b = fit.bound(0.97, 0.97)
    assert b.value > b.estimate > fit.threshold and b.reason is None
    assert "profile likelihood" in b.method and "2 * confidence - 1" in b.method
    cut = scipy.stats.chi2.ppf(2 * 0.97 - 1, 1)
    assert _reference_profile_deviance(fit, b.value, 0.97) == pytest.approx(cut, abs=1e-4)
    inside = b.estimate + 0.99 * (b.value - b.estimate)
    assert _reference_profile_deviance(fit, inside, 0.97) < cut


def test_bound_approaches_the_delta_method_limit():
    # With N_u ~ 5,000 exponential excesses the profile limit tends to the closed-form Wald
    # limit x_hat + z se(x_hat) (delta method, gradients written by hand). Their half-widths
    # differ at second order: the quantile's curvature in xi, sigma g^2 xi / 2 beside the
    # linear sigma g, gives a relative (g / 3) z se(xi) = (6.5 / 3) 1.88 / sqrt(5000) ~ 6%
    # (g = log(zeta / p_c), se(xi) ~ 1 / sqrt(N_u) at xi = 0), and the likelihood's skewness
    # adds a term of the same order: 15% bounds it.
    top = draw(exponential, seed=12, blocks=500, block_size=50, k=50)
    fit = fit_pot(top, block_size=50, threshold=-math.log(0.2))
    assert fit.u_min == -math.inf and 4500 < fit.exceedances < 5500
    b = fit.bound(0.97, 0.97)
    p_c = -math.expm1(math.log(0.97) / 50)
    zeta, s, xi = fit.zeta, fit.sigma, fit.xi
    g = math.log(zeta / p_c)
    d_zeta = s * math.exp(xi * g) / zeta
    d_sx = np.array(
        [math.expm1(xi * g) / xi, s * (g * math.exp(xi * g) / xi - math.expm1(xi * g) / xi**2)]
    )
    se = math.sqrt(d_zeta**2 * zeta * (1 - zeta) / fit.n + d_sx @ fit.cov @ d_sx)
    wald = b.estimate + scipy.stats.norm.ppf(0.97) * se
    assert (b.value - b.estimate) == pytest.approx(wald - b.estimate, rel=0.15)


def test_bound_below_threshold_has_no_value(pareto_fit):
    b = pareto_fit.bound(content=0.01, confidence=0.97)
    assert b.value is None and b.estimate is None
    assert "below the threshold" in b.reason and "GEV" in b.reason
    assert pareto_fit.quantile(0.01) is None


def test_json_round_trip(pareto_fit):
    text = json.dumps(pareto_fit.to_dict())
    back = POTFit.from_dict(json.loads(text))
    assert back.bound().value == pareto_fit.bound().value
    for name in ("threshold", "zeta", "sigma", "xi", "se_xi", "nll", "regular", "warnings"):
        assert getattr(back, name) == getattr(pareto_fit, name)
    np.testing.assert_array_equal(back.excesses, pareto_fit.excesses)
    np.testing.assert_array_equal(back.stability.xi_low, pareto_fit.stability.xi_low)
    assert back.stability.chosen == pareto_fit.stability.chosen
    json.dumps(pareto_fit.bound().to_dict())


# ------------------------------------------------------------------ bad input


def test_bad_input_gives_clear_errors():
    top = draw(exponential, seed=13)
    u_min = float(top[:, -1].max())
    with pytest.raises(ValueError, match=r"below u_min = "):
        fit_pot(top, block_size=100, threshold=u_min - 0.1)
    with pytest.raises(ValueError, match="exceedances; at least 30"):
        fit_pot(top, block_size=100, threshold=float(np.sort(top.ravel())[-10]))
    with pytest.raises(ValueError, match="too few exceedances"):
        fit_pot(top[:1], block_size=100)
    bad = top.copy()
    bad[3, 5], bad[17, 0] = np.nan, np.inf
    with pytest.raises(ValueError, match=r"2 blocks hold NaN or inf values \(blocks 3, 17\)"):
        fit_pot(bad, block_size=100)
    with pytest.raises(ValueError, match=r"descending order.*blocks 4\)"):
        fit_pot(np.concatenate([top[:4], top[4:5, ::-1], top[5:]]), block_size=100)
    with pytest.raises(ValueError, match="smaller than the 16 runs kept"):
        fit_pot(top, block_size=10)
    with pytest.raises(ValueError, match="2-D"):
        fit_pot(top[:, 0], block_size=100)
    with pytest.raises(ValueError, match="confidence"):
        fit_pot(top, block_size=100, confidence=1.0)
    fit = fit_pot(top, block_size=100)
    with pytest.raises(ValueError, match="content"):
        fit.bound(1.0)
    with pytest.raises(ValueError, match="confidence"):
        fit.bound(0.97, 0.3)


# ------------------------------------------------------------------ figures


def test_figures(pareto_fit, tmp_path):
    figure = plot_threshold_stability(pareto_fit)
    assert isinstance(figure, Figure) and len(figure.axes) == 2
    assert pareto_fit.threshold in {line.get_xdata()[0] for line in figure.axes[0].get_lines()}
    figure.savefig(tmp_path / "stability.png")
    shared = Figure()
    ax = shared.add_subplot()
    assert plot_threshold_stability(pareto_fit, ax=ax) is shared and len(shared.axes) == 2
    tail = plot_pot_tail(pareto_fit)
    assert tail.axes[0].get_yscale() == "log"
    tail.savefig(tmp_path / "tail.png")
    bounded = fit_pot(draw(beta13, seed=8, block_size=1000), block_size=1000)
    labels = [line.get_label() for line in plot_pot_tail(bounded).axes[0].get_lines()]
    assert any("extrapolation" in label for label in labels)
    with pytest.raises(ValueError, match="POTFit"):
        plot_pot_tail(object())


# ------------------------------------------------------------------ coverage


@pytest.mark.slow
@pytest.mark.parametrize("tail", [pareto(3.0), normal, beta13], ids=["pareto", "normal", "beta"])
def test_bound_coverage(tail):
    # 100 certificates of 200 blocks of 100 runs (k = 16), the automatic threshold each time.
    # If the bound's coverage is at least 0.97 the number holding is at least
    # Binomial(100, 0.97), whose 0.1% quantile (91) is the cut: a sound bound fails this with
    # probability <= 0.001. Over 600 other repetitions the coverage measured 0.975 (Pareto),
    # 0.940 (normal) and 0.942 (Beta), the block-maximum GEV bound's 0.972, 0.950 and 0.942:
    # this guards against gross failures, it cannot resolve a shortfall of a few points.
    reps, n = 100, 100
    truth = block_max_quantile(tail, 0.97, n)
    holding = 0
    for rep in range(reps):
        top = draw(tail, seed=1000 + rep, block_size=n)
        bound = fit_pot(top, block_size=n).bound(0.97, 0.97)
        holding += bound.value is not None and bound.value >= truth
    assert holding >= scipy.stats.binom.ppf(0.001, reps, 0.97)
