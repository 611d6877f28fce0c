"""Fit methods as values: `MLE()`, `Bayes(...)`, their names, and the one function that chooses."""

import pickle
import re
from pathlib import Path

import jax
import numpy as np
import pytest

import assay
from assay.certify.fit_methods import FIT_METHODS, MLE, Bayes, choose_fit_method
from assay.certify.gev import fit_gev

DATA = Path(__file__).parent.parent / "data"
SMALL = {"chains": 2, "warmup": 20, "draws": 20}
"""A NUTS run too short to mean anything, long enough to show which options it ran with."""


@pytest.fixture(scope="module")
def portpirie() -> np.ndarray:
    return np.genfromtxt(DATA / "portpirie.csv", delimiter=",", skip_header=1, ndmin=2)[:, 1]


def test_names_are_the_methods_with_their_defaults():
    assert FIT_METHODS == ("mle", "bayes")
    assert choose_fit_method("mle") == MLE()
    assert choose_fit_method("bayes") == Bayes(chains=4, warmup=1000, draws=2000)
    assert choose_fit_method("bayes", draws=500, chains=None) == Bayes(draws=500)
    value = Bayes(chains=3)
    assert choose_fit_method(value) is value
    assert assay.MLE is MLE and assay.Bayes is Bayes


def test_methods_are_frozen_values():
    method = Bayes(chains=2)
    with pytest.raises(AttributeError):
        method.chains = 3  # type: ignore[misc]
    assert method == Bayes(chains=2) and hash(method) == hash(Bayes(chains=2))
    assert method.settings() == {"chains": 2, "warmup": 1000, "draws": 2000, "target_accept": 0.95}
    assert (MLE.needs_key, Bayes.needs_key) == (False, True)
    # Coverage studies ship the method to executor workers.
    assert pickle.loads(pickle.dumps(method)) == method
    with pytest.raises(TypeError):
        Bayes(2)  # type: ignore[misc]  # options by name only


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"chains": 0}, "chains must be an integer >= 1, got 0"),
        ({"warmup": 2.5}, "warmup must be an integer >= 1, got 2.5"),
        ({"draws": 1}, "draws must be an integer >= 2, got 1"),
        ({"chains": True}, "chains must be an integer >= 1, got True"),
        ({"target_accept": 1.0}, "target_accept must be a number in (0, 1), got 1.0"),
    ],
)
def test_bayes_refuses_options_out_of_range(options, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        Bayes(**options)


@pytest.mark.parametrize(
    ("method", "options", "message"),
    [
        ("moments", {}, "method must be 'mle' or 'bayes', or a method value"),
        (None, {}, "method must be 'mle' or 'bayes'"),
        (Bayes, {}, "got the class Bayes: pass method=Bayes()"),
        ("mle", {"draws": 500}, "draws is an option of Bayes, not of 'mle'; pass method=Bayes("),
        (MLE(), {"chains": 2}, "chains is an option of Bayes, not of MLE()"),
        (
            Bayes(chains=2),
            {"draws": 500},
            "draws=500 was given beside method=Bayes(chains=2, warmup=1000, draws=2000, "
            "target_accept=0.95), which holds its own options; pass "
            "method=Bayes(chains=2, warmup=1000, draws=500, target_accept=0.95) instead",
        ),
        ("bayes", {"samples": 5}, "samples is not an option of any fit method"),
    ],
)
def test_choosing_refuses_what_it_cannot_run(method, options, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        choose_fit_method(method, **options)


def test_fit_gev_takes_a_value_or_a_name_alike(portpirie):
    assert fit_gev(portpirie, MLE()).to_dict() == fit_gev(portpirie, "mle").to_dict()
    with pytest.raises(ValueError, match="chains is an option of Bayes, not of 'mle'"):
        fit_gev(portpirie, "mle", chains=2)
    with pytest.raises(ValueError, match=re.escape("method='bayes' needs a random key")):
        fit_gev(portpirie, Bayes())


@pytest.mark.slow
def test_a_bayes_value_runs_nuts_with_its_options(portpirie):
    key = jax.random.key(0)
    by_value = fit_gev(portpirie, Bayes(**SMALL), key=key)
    by_name = fit_gev(portpirie, "bayes", key=key, **SMALL)
    assert by_value.to_dict() == by_name.to_dict()
    assert by_value.samples is not None and by_value.samples["xi"].shape == (2 * 20,)
    assert {name: by_value.diagnostics[name] for name in Bayes().settings()} == {
        **SMALL,
        "target_accept": 0.95,
    }
    # The target acceptance reaches NUTS: step-size adaptation, and so the draws, change.
    other = fit_gev(portpirie, Bayes(**SMALL, target_accept=0.6), key=key)
    assert other.diagnostics["target_accept"] == 0.6
    assert not np.array_equal(other.samples["xi"], by_value.samples["xi"])


@pytest.mark.slow
def test_one_chain_gives_scalar_parameters(portpirie):
    fit = fit_gev(portpirie, Bayes(chains=1, warmup=20, draws=30), key=jax.random.key(1))
    assert fit.samples is not None
    assert {name: draws.shape for name, draws in fit.samples.items()} == {
        "mu": (30,),
        "sigma": (30,),
        "xi": (30,),
    }
    assert np.isfinite(fit.mu) and isinstance(fit.diagnostics["r_hat_max"], float)
