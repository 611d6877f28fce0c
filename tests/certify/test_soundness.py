"""KS soundness rows: hypothesis/alternative mapping checked where the truth is known."""

import json

import jax
import numpy as np
import pytest
import scipy.stats

from assay.certify.gev import GEVFit, fit_gev
from assay.certify.gev_distribution import gev_sample
from assay.certify.soundness import Soundness, ks_soundness


def _exact_fit(mu=0.0, sigma=1.0, xi=-0.1) -> GEVFit:
    """A 'fit' equal to the truth with zero standard errors: every level GEVD is the truth."""
    return GEVFit("mle", mu, sigma, xi, 0.0, 0.0, 0.0, 0.0, 10, np.arange(10.0))


def test_scipy_alternative_semantics():
    # scipy docs: alternative="less" has H1 F_data(x) < G(x) somewhere, i.e. data stochastically
    # LARGER than G. Checked here on data shifted right by half a standard deviation.
    x = np.random.default_rng(0).normal(0.5, 1.0, 400)
    assert scipy.stats.kstest(x, scipy.stats.norm.cdf, alternative="less").pvalue < 1e-6
    assert scipy.stats.kstest(x, scipy.stats.norm.cdf, alternative="greater").pvalue > 0.5


@pytest.mark.parametrize("shift", [-0.5, 0.0, 0.5])
def test_shifted_holdout_is_flagged(shift):
    # Holdout from the truth shifted by `shift` (in units of sigma = 1): shifted right means the
    # fitted GEVD sits LEFT of the data, i.e. it is optimistic.
    key_fit, key_hold = jax.random.split(jax.random.key(7))
    train = np.asarray(gev_sample(key_fit, 0.0, 1.0, -0.1, (500,)))
    hold = np.asarray(gev_sample(key_hold, 0.0, 1.0, -0.1, (500,))) + shift
    s = ks_soundness(fit_gev(train), hold)
    assert s.optimistic == (shift > 0)
    assert s.conservative == (shift < 0)
    assert s.sound == (shift <= 0)
    assert s.rows[0].name == "false optimism" and s.rows[0].alternative == "less"
    assert s.rows[1].name == "conservatism" and s.rows[1].alternative == "greater"
    assert s.rows[0].conclusion.startswith("Reject") == s.optimistic


def test_exact_distribution_rejected_at_nominal_rate():
    # With the level GEVD equal to the truth, each one-sided KS test rejects with probability
    # about alpha = 0.05. Over 200 holdouts the count is ~ Binomial(200, 0.05): mean 10, sd 3.1;
    # accept 1..22 (beyond 3.8 sd). Fixed seed.
    fit = _exact_fit()
    keys = jax.random.split(jax.random.key(1), 200)
    opt = cons = 0
    for k in keys:
        s = ks_soundness(fit, np.asarray(gev_sample(k, 0.0, 1.0, -0.1, (100,))))
        opt += s.optimistic
        cons += s.conservative
    assert 1 <= opt <= 22
    assert 1 <= cons <= 22


def test_round_trip_and_validation():
    fit = _exact_fit()
    hold = np.asarray(gev_sample(jax.random.key(2), 0.0, 1.0, -0.1, (50,)))
    s = ks_soundness(fit, hold)
    assert Soundness.from_dict(json.loads(json.dumps(s.to_dict()))) == s
    with pytest.raises(ValueError, match="holdout"):
        ks_soundness(fit, hold[:3])
    with pytest.raises(ValueError, match="holdout"):
        ks_soundness(fit, np.r_[hold, np.nan])
    with pytest.raises(ValueError, match="level"):
        ks_soundness(fit, hold, level=0.3)
    with pytest.raises(ValueError, match="alpha"):
        ks_soundness(fit, hold, alpha=0.0)
