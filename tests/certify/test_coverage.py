"""Coverage study: exact parents, and the default rule's coverage against its confidence."""

import json
import math

import jax
import numpy as np
import pytest
import scipy.special
import scipy.stats

from assay.certify import coverage
from assay.certify.coverage import (
    BATTERIES,
    PARENTS,
    BatteryCell,
    battery_cell,
    coverage_study,
    run_battery,
)
from assay.certify.fit_methods import MLE, Bayes


@pytest.mark.parametrize("name", ["exponential", "gev0.2", "pareto"])
def test_block_maxima_are_exact(name):
    # Block maxima by inversion against the closed-form block-maximum CDF F^n.
    n = 1000
    cdfs = {
        "exponential": lambda x: (1 - np.exp(-x)) ** n,
        "gev0.2": lambda x: scipy.stats.genextreme.cdf(x, -0.2) ** n,
        "pareto": lambda x: (1 - x**-3.0) ** n,
    }
    log_u = np.log(np.random.default_rng(3).uniform(size=2000))
    m = PARENTS[name].block_maxima(log_u, n)
    assert scipy.stats.kstest(m, cdfs[name]).pvalue > 0.01
    q = PARENTS[name].block_max_quantile(0.97, n)
    assert cdfs[name](q) == pytest.approx(0.97, rel=1e-9)


def test_small_study_and_validation():
    r = coverage_study(
        "gev0", key=jax.random.key(0), repetitions=4, blocks=30, rules=("paper", "order")
    )
    assert r.rules["order"].absent == 4  # 30 blocks cannot give a 97%/97% order bound
    assert math.isnan(r.rules["order"].fraction)
    assert r.rules["paper"].present == 4
    json.dumps(r.to_dict())
    with pytest.raises(ValueError, match="parent"):
        coverage_study("cauchy", key=jax.random.key(0))
    with pytest.raises(ValueError, match="rules"):
        coverage_study("gev0", key=jax.random.key(0), rules=("magic",))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="blocks"):
        coverage_study("gev0", key=jax.random.key(0), blocks=5)
    with pytest.raises(ValueError, match="method must be 'mle' or 'bayes'"):
        coverage_study("gev0", key=jax.random.key(0), method="moments")


def test_a_study_measures_the_stated_rule_as_a_certificate_states_it():
    from assay.certify.coverage_parents import exact_maxima
    from assay.certify.rules import guarded_bounds

    key = jax.random.key(8)
    r = coverage_study("normal", key=key, block_size=50, blocks=20, repetitions=4)
    assert list(r.rules) == ["guarded", "calibrated", "coherent", "paper", "order"]
    maxima = exact_maxima(PARENTS["normal"], key=key, repetitions=4, blocks=20, n=50)
    stated = guarded_bounds(maxima, 0.97, 0.97)
    # 20 blocks are too few for the order statistic: each stated number is the GEV's.
    assert [s.rule for s in stated] == ["calibrated"] * 4
    assert r.rules["guarded"].present == 4
    assert r.rules["guarded"].holding == sum(s.bound >= r.true_quantile for s in stated)
    ratios = [s.bound / r.true_quantile for s in stated]
    assert r.rules["guarded"].median_ratio == pytest.approx(float(np.median(ratios)), rel=1e-12)


def test_a_method_value_studies_as_its_name():
    study = dict(key=jax.random.key(5), repetitions=3, blocks=30, rules=("coherent", "paper"))
    by_name = coverage_study("gev0", method="mle", **study)
    by_value = coverage_study("gev0", method=MLE(), **study)
    assert by_value.to_dict() == by_name.to_dict()
    assert (by_value.method, by_value.fit_options) == ("mle", {})


def test_a_bayes_study_gives_each_repetition_its_own_fit_key(monkeypatch):
    seen = []
    real = coverage.fit_gev

    def spy(data, method, *, key=None):
        seen.append((method, None if key is None else jax.random.key_data(key).tolist()))
        return real(data, "mle")  # NUTS itself is tested with the GEV fits

    monkeypatch.setattr(coverage, "fit_gev", spy)
    method = Bayes(chains=2, draws=100)
    result = coverage_study(
        "gev0", key=jax.random.key(5), repetitions=2, blocks=30, rules=("paper",), method=method
    )
    assert [m for m, _ in seen] == [method, method]
    keys = [k for _, k in seen]
    assert None not in keys and keys[0] != keys[1]
    assert result.method == "bayes" and result.fit_options == method.settings()


@pytest.mark.slow
@pytest.mark.parametrize("parent", ["gev-0.3", "gev0.2"])
def test_default_rule_coverage_matches_confidence(parent):
    # 100 certificates of 200 maxima; if the coherent rule's true coverage is 0.97 the count
    # holding is ~ Binomial(100, 0.97), and the 95% Clopper-Pearson interval of the observed
    # fraction contains 0.97 except with probability about 5% (fixed key: deterministic here).
    r = coverage_study(parent, key=jax.random.key(2024), repetitions=100)
    c = r.rules["coherent"]
    assert c.present == 100 and c.absent == 0
    assert c.ci_low <= 0.97 <= c.ci_high
    # Bounds sit above the truth, but not absurdly (less than 1.5x the true quantile).
    assert 1.0 <= c.median_ratio < 1.5
    # Wilks' bound is exact at any sample size: coverage >= 0.97 in expectation.
    assert r.rules["order"].ci_high >= 0.97


@pytest.mark.slow
def test_the_stated_bound_holds_on_the_quick_battery():
    # 100 certificates a cell. If a cell's true coverage is at least 0.97, the number holding is
    # at least Binomial(100, 0.97), which falls to 92 or below with probability about 0.02: a
    # cell below 0.93 is evidence of a broken rule, not bad luck (the key is fixed).
    cells = run_battery("quick", key=jax.random.key(11))
    parents, sizes, counts, repetitions = BATTERIES["quick"]
    assert len(cells) == len(parents) * len(sizes) * len(counts)
    for name, cell in cells.items():
        assert cell.stated.absent == 0, name  # 200 blocks reach the order statistic
        assert cell.stated.fraction >= 0.93, (name, cell.stated)
        assert sum(cell.rules_used.values()) == repetitions
    # Bounded parents are certified by the order statistic, and tightly.
    assert cells["power-diverging/100x200"].rules_used["order"] == repetitions
    assert cells["uniform/100x200"].stated.median_ratio < 1.01


@pytest.mark.slow
def test_the_battery_can_fail_a_rule_it_should():
    # The chi-square profile bound alone on a parent whose density diverges at its end point
    # (xi = -2): the fit sits at the search limit and the bound covers far below 97%.
    result = coverage_study(
        "power-diverging",
        key=jax.random.key(11),
        block_size=100,
        blocks=200,
        repetitions=20,
        rules=("coherent",),
    )
    # Its coverage there is about 0.1: 10 or more of 20 holding has probability below 1e-5.
    assert result.rules["coherent"].fraction < 0.5


def test_battery_parents_have_exact_block_maxima():
    # The new parents' block maxima against their closed-form block-maximum CDFs F^n.
    n = 100
    limit = -scipy.special.ndtri(1e-3)
    cdfs = {
        "power-diverging": lambda x: (1 - (1 - x) ** 0.5) ** n,
        "power-vanishing": lambda x: (1 - (1 - x) ** 5) ** n,
        "lognormal": lambda x: scipy.stats.lognorm.cdf(x, 1.0) ** n,
        "student-t3": lambda x: scipy.stats.t.cdf(x, 3) ** n,
        "gev0.5": lambda x: scipy.stats.genextreme.cdf(x, -0.5) ** n,
        "saturated-normal": lambda x: np.where(x >= limit, 1.0, scipy.stats.norm.cdf(x) ** n),
    }
    log_u = np.log(np.random.default_rng(4).uniform(size=2000))
    for name, cdf in cdfs.items():
        m = PARENTS[name].block_maxima(log_u, n)
        if name == "saturated-normal":
            # An atom at the limit of probability 1 - (1 - 1e-3)^100 = 0.095.
            atom = np.mean(m == limit)
            assert abs(atom - (1 - (1 - 1e-3) ** n)) < 4 * math.sqrt(0.095 * 0.905 / 2000)
            m = m[m < limit]
            below = scipy.stats.norm.cdf(limit) ** n
            conditional = scipy.stats.kstest(m, lambda x, b=below: scipy.stats.norm.cdf(x) ** n / b)
            assert conditional.pvalue > 0.01
        else:
            assert scipy.stats.kstest(m, cdf).pvalue > 0.01, name


def test_unknown_battery_and_parent():
    with pytest.raises(ValueError, match="unknown battery 'huge'"):
        run_battery("huge", key=jax.random.key(0))
    with pytest.raises(ValueError, match="the known parents are"):
        battery_cell("cauchy", key=jax.random.key(0), block_size=10, blocks=20, repetitions=2)


def test_a_pot_battery_cell_bounds_the_same_blocks_with_both_methods():
    from assay.certify.pot import top_order_statistics
    from assay.certify.rules import guarded_bounds

    key = jax.random.key(5)
    cell = battery_cell("exponential", key=key, block_size=100, blocks=60, repetitions=3, pot=True)
    assert cell.pot is not None and cell.pot.present + cell.pot.absent == 3
    assert BatteryCell.from_dict(cell.to_dict()) == cell
    # The stated bound is fitted to the maxima of the very blocks the threshold model sees:
    # repetition r's top runs, drawn from fold_in(key, r).
    law = PARENTS["exponential"]
    maxima = np.stack(
        [
            top_order_statistics(
                jax.random.fold_in(key, r),
                blocks=60,
                block_size=100,
                k=16,
                tail_quantile=law.tail_quantile,
            )[:, 0]
            for r in range(3)
        ]
    )
    stated = [s.bound for s in guarded_bounds(maxima, 0.97, 0.97)]
    assert cell.stated.present == sum(b is not None for b in stated)
    assert cell.stated.holding == sum(b >= cell.true_quantile for b in stated if b is not None)
    plain = battery_cell("exponential", key=key, block_size=100, blocks=60, repetitions=3)
    assert plain.pot is None and BatteryCell.from_dict(plain.to_dict()) == plain
    assert "pot" in BATTERIES and all(p in PARENTS for p in BATTERIES["pot"][0])
