"""The stated bound: calibration, the guards, and each case's reason."""

import math

import jax
import numpy as np
import pytest
import scipy.stats

from assay.certify import rules
from assay.certify.gev_distribution import gev_sample
from assay.certify.rules import (
    RULES,
    STATED_RULE,
    calibrated_crit,
    calibration_levels,
    clopper_pearson,
    guarded_bounds,
    rule_description,
)


def test_every_rule_says_what_its_number_is():
    assert STATED_RULE in RULES
    assert set(RULES) == {"guarded", "calibrated", "coherent", "paper", "order", "pot"}
    assert all(len(rule_description(rule)) > 30 for rule in RULES)
    with pytest.raises(ValueError, match="unknown bound rule 'magic'"):
        rule_description("magic")


def test_calibration_tends_to_the_chi_square_value_with_many_maxima():
    # With 1,000 maxima of a Gumbel the signed root is nearly N(0, 1). With a known shape
    # (xi_se = 0) the critical value is the root's 98% quantile (a third of the 3% error
    # budget is kept for the shape's interval): z = 2.054. The bootstrap's quantile of 1,000
    # replicates has a standard error of about sqrt(0.98 * 0.02 / 1000) / phi(z) = 0.09, and
    # the remaining finite-sample skew is a few hundredths, so the root must lie within 0.25.
    root = math.sqrt(2 * calibrated_crit(0.0, 0.0, 1000, 0.97, 0.97))
    assert abs(root - scipy.stats.norm.ppf(0.98)) < 0.25
    # Deterministic (a fixed internal bootstrap key) and cached.
    assert calibrated_crit(0.0, 0.0, 1000, 0.97, 0.97) == calibrated_crit(
        0.0, 0.0, 1000, 0.97, 0.97
    )


def test_calibration_interpolates_between_grid_shapes():
    low = calibrated_crit(0.1, 0.0, 100, 0.97, 0.97)
    high = calibrated_crit(0.2, 0.0, 100, 0.97, 0.97)
    middle = calibrated_crit(0.15, 0.0, 100, 0.97, 0.97)
    assert middle == pytest.approx((low + high) / 2, rel=1e-12)
    # Beyond the grid the end is used.
    assert calibrated_crit(5.0, 0.0, 100, 0.97, 0.97) == calibrated_crit(2.0, 0.0, 100, 0.97, 0.97)


def test_calibration_takes_the_largest_value_over_the_shapes_interval():
    # Berger-Boos: the critical value at (xi, xi_se) is the largest known-shape value over
    # xi ± z * xi_se with z for a two-sided 99% interval (at 97% confidence).
    interval, level = calibration_levels(0.97)
    assert (interval, level) == pytest.approx((0.99, 0.98), abs=1e-12)
    z = scipy.stats.norm.ppf(0.995)
    xi, se = 0.23, 0.12
    shapes = np.union1d(
        np.linspace(xi - z * se, xi + z * se, 41), np.round(np.arange(-2, 21) / 10, 10)
    )
    shapes = shapes[(shapes >= xi - z * se) & (shapes <= xi + z * se)]
    known = [calibrated_crit(float(s), 0.0, 100, 0.97, 0.97) for s in shapes]
    assert calibrated_crit(xi, se, 100, 0.97, 0.97) == pytest.approx(max(known), rel=1e-12)
    # A wider interval never lowers it.
    assert calibrated_crit(xi, 2 * se, 100, 0.97, 0.97) >= calibrated_crit(xi, se, 100, 0.97, 0.97)
    with pytest.raises(ValueError, match="xi_se must be finite"):
        calibrated_crit(xi, math.nan, 100, 0.97, 0.97)


def fixed_crit(xi, xi_se, n, content, confidence):
    return float(scipy.stats.chi2.ppf(2 * confidence - 1, 1)) / 2


def test_a_regular_fit_states_the_gev_bound_never_below_the_order_statistic():
    data = np.asarray(gev_sample(jax.random.key(3), 0.0, 1.0, 0.1, (6, 200)))
    for stated in guarded_bounds(data, 0.97, 0.97, crit=fixed_crit):
        assert stated.regular and stated.order is not None
        assert stated.bound == max(stated.calibrated, stated.order)
        assert stated.rule == ("calibrated" if stated.calibrated >= stated.order else "order")
        assert not stated.extrapolated


def test_few_blocks_make_the_gev_bound_an_extrapolation():
    data = np.asarray(gev_sample(jax.random.key(3), 0.0, 1.0, 0.1, (2, 100)))
    for stated in guarded_bounds(data, 0.97, 0.97, crit=fixed_crit):
        assert stated.order is None and stated.extrapolated
        assert stated.bound == stated.calibrated
        assert "model extrapolation" in stated.reason and "need 116" in stated.reason


def test_an_irregular_fit_states_the_order_statistic_or_nothing():
    u = np.random.default_rng(1).uniform(size=(2, 200))
    diverging = 1.0 - u**2  # density diverges at the end point 1: xi = -2
    for stated in guarded_bounds(diverging, 0.97, 0.97, crit=fixed_crit):
        assert stated.rule == "order" and not stated.regular
        assert "xi at the search limit -1" in stated.reason
    rows = guarded_bounds(diverging, 0.97, 0.97, crit=fixed_crit)
    np.testing.assert_array_equal([r.bound for r in rows], np.sort(diverging, axis=1)[:, 198])
    (few,) = guarded_bounds(diverging[:1, :100], 0.97, 0.97, crit=fixed_crit)
    assert few.bound is None and few.rule is None
    assert few.reason.startswith("no bound: the GEV fit is irregular")


def test_a_shape_below_minus_one_half_states_the_order_statistic():
    # Maxima of F(x) = 1 - (1 - x)^2 over 100 draws: xi-hat near -1/2 to -1, inside the range.
    u = np.random.default_rng(2).uniform(size=(8, 200))
    data = 1.0 - (1.0 - u ** (1 / 100)) ** 0.5
    stated = guarded_bounds(data, 0.97, 0.97, crit=fixed_crit)
    shaped = [s for s in stated if s.regular and "Smith 1985" in s.reason]
    assert shaped, [s.reason for s in stated]
    assert all(s.rule == "order" and s.bound == s.order for s in shaped)


def test_a_row_of_one_value_gets_the_constant_bound_among_fitted_rows():
    # A saturated metric's certificate (every maximum at the limit) beside ordinary ones: the
    # atom is bounded as a certificate bounds it, and the other rows as if fitted alone.
    data = np.array(gev_sample(jax.random.key(3), 0.0, 1.0, 0.1, (3, 200)))
    data[1] = 2.5
    rows = guarded_bounds(data, 0.97, 0.97, crit=fixed_crit)
    assert rows[1] == rules.constant_bound(data[1], 0.97, 0.97) and rows[1].bound == 2.5
    for row in (0, 2):
        assert rows[row] == guarded_bounds(data[row : row + 1], 0.97, 0.97, crit=fixed_crit)[0]
    (few,) = guarded_bounds(np.full((1, 50), 2.5), 0.97, 0.97, crit=fixed_crit)
    assert few.bound is None and "too few" in few.reason


def test_clopper_pearson_matches_scipy():
    for k, n in ((0, 50), (3, 1000), (50, 50), (17, 400)):
        ci = scipy.stats.binomtest(k, n).proportion_ci(confidence_level=0.97, method="exact")
        low, high = clopper_pearson(k, n, 0.97)
        assert low == pytest.approx(ci.low, abs=1e-12)
        assert high == pytest.approx(ci.high, rel=1e-9)
    assert all(math.isnan(v) for v in clopper_pearson(0, 0, 0.95))


def test_bad_arguments():
    data = np.asarray(gev_sample(jax.random.key(0), 0.0, 1.0, 0.0, (1, 50)))
    with pytest.raises(ValueError, match=r"\(B, n\)"):
        guarded_bounds(data[0], 0.97, 0.97)
    with pytest.raises(ValueError, match="content"):
        guarded_bounds(data, 1.0, 0.97)
    with pytest.raises(ValueError, match="confidence"):
        guarded_bounds(data, 0.97, 0.0)
    assert rules._blocks_needed(0.97, 0.97) == 116
