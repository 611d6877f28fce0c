"""Coverage study: exact parents, and the default rule's coverage against its confidence."""

import json
import math

import jax
import numpy as np
import pytest
import scipy.stats

from assay.certify.coverage import PARENTS, coverage_study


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
