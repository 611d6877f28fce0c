"""Certificates: held-out blocks, bounds, statements, failures, JSON, sensitivity of a linear J."""

import json
import math
import os
import re
import stat

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
import scipy.stats

from assay.certify import certificate as certificate_module
from assay.certify import from_maxima
from assay.certify.certificate import RULES, Certificate, certify, sensitivity
from assay.certify.fit_methods import MLE, Bayes
from assay.certify.gev import fit_gev
from assay.certify.rules import rule_description
from assay.certify.sampling import block_maxima, design_hash
from assay.problem import DesignProblem

DESIGN = jnp.array([1.0])


def simple_problem():
    return DesignProblem(
        DESIGN,
        exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Uniform(0.0, 1.0)},
        simulate=lambda theta, phi: theta[0] * phi["a"] + phi["b"],
        cost=lambda trace: trace,
        # 1 - sqrt(1 - b): end point 1, P(1 - J < t) = t^2, a GEV shape of -1/2
        metrics={"bounded": lambda trace: 1.0 - jnp.sqrt(1.0 - (trace - jnp.floor(trace)))},
    )


@pytest.fixture(scope="module")
def certificate():
    return certify(
        simple_problem(), DESIGN, key=jax.random.key(3), blocks=80, block_size=50, holdout=40
    )


def test_fit_and_holdout_blocks_are_disjoint(certificate):
    problem = simple_problem()
    key = jax.random.key(3)
    fitted = block_maxima(problem, DESIGN, key=key, blocks=80, block_size=50)
    held = block_maxima(problem, DESIGN, key=key, blocks=40, block_size=50, start=80)
    assert certificate.maxima.tobytes() == fitted.maxima.tobytes()
    assert certificate.holdout_maxima.tobytes() == held.maxima.tobytes()
    assert certificate.fit is not None
    assert certificate.fit.n == 80
    np.testing.assert_array_equal(certificate.fit.data, fitted.maxima)
    assert certificate.provenance["sizes"]["fit_blocks"] == [0, 79]
    assert certificate.provenance["sizes"]["holdout_blocks"] == [80, 119]
    assert certificate.simulations == 120 * 50


def test_bounds_and_statement(certificate):
    fit = certificate.fit
    assert set(certificate.bounds) == set(RULES)
    for rule in ("coherent", "paper", "order"):
        assert certificate.bounds[rule] == fit.bound(0.97, 0.97, rule)
    stated = certificate.stated
    assert certificate.bound == certificate.bounds["guarded"] == stated.bound
    assert certificate.bounds["calibrated"] == stated.calibrated
    # 80 blocks are too few for a 97%/97% order statistic (115 needed): a model extrapolation
    assert certificate.bounds["order"] is None and stated.extrapolated
    assert stated.rule == "calibrated" and "model extrapolation" in stated.reason
    # the calibrated bound covers 97% of blocks with margin: above the fitted 97% quantile
    assert certificate.bound > float(fit.quantile(0.97))
    assert certificate.prob_bounded == fit.prob_bounded()
    assert certificate.soundness is not None
    assert certificate.soundness.n_holdout == 40
    statement = certificate.statement
    assert statement.startswith("With 97% confidence, at least 97% of blocks of 50 runs")
    assert f"at or below {certificate.bound:.3g}" in statement
    assert stated.reason in statement
    exceedances = certificate.exceedances
    assert exceedances.threshold == certificate.bound and exceedances.samples == 6000
    assert f"{exceedances.count:,} of 6,000 runs exceed {certificate.bound:.3g}" in statement
    if not certificate.credibly_bounded:
        assert "no run exceeds" not in statement
    table = certificate.summary_table()
    assert f"{certificate.bound:.3g}" in table
    assert "6,000" in table
    assert statement in table
    for rule in RULES:
        assert rule_description(rule) in table


def test_the_exceedance_count_is_exact_and_its_interval_is_clopper_pearson():
    problem = simple_problem()
    key = jax.random.key(8)
    threshold = 2.5
    result = certify(
        problem, DESIGN, key=key, blocks=20, block_size=30, holdout=5, threshold=threshold
    )
    sample = block_maxima(problem, DESIGN, key=key, blocks=25, block_size=30)
    exceedances = result.exceedances
    # every sample above 2.5 is among its block's 16 largest here (count below 16 a block)
    assert exceedances.exact
    assert exceedances.count == int(np.sum(sample.top > threshold))
    assert exceedances.samples == 25 * 30
    # Clopper-Pearson: the limits are the beta quantiles at (1 -/+ 0.97) / 2
    k, n = exceedances.count, exceedances.samples
    assert exceedances.low == pytest.approx(scipy.stats.beta.ppf(0.015, k, n - k + 1))
    assert exceedances.high == pytest.approx(scipy.stats.beta.ppf(0.985, k + 1, n - k))
    for bad in (math.nan, "high", math.inf):
        with pytest.raises(ValueError, match="threshold must be"):
            certify(problem, DESIGN, key=key, blocks=10, block_size=5, holdout=0, threshold=bad)


def test_provenance(certificate):
    provenance = certificate.provenance
    assert provenance["design_hash"] == design_hash(simple_problem(), DESIGN)
    assert provenance["key_data"] == np.asarray(jax.random.key_data(jax.random.key(3))).tolist()
    assert set(provenance["versions"]) >= {"assay", "jax", "numpyro", "scipy", "python"}
    assert provenance["utc"].endswith("+00:00")
    assert provenance["timings"]["total_s"] >= provenance["timings"]["sampling_s"] >= 0
    assert provenance["precision"] == "double"


def test_a_single_precision_certificate_says_so():
    single = certify(
        simple_problem(),
        DESIGN,
        key=jax.random.key(3),
        blocks=20,
        block_size=20,
        holdout=0,
        precision="single",
    )
    assert single.provenance["precision"] == "single"
    rows = [line.split() for line in single.summary_table().splitlines()]
    assert ["precision", "single"] in rows


def test_json_round_trip(certificate, tmp_path):
    path = certificate.save(tmp_path / "out" / "certificate.json")
    loaded = Certificate.load(path)
    assert loaded.to_dict() == json.loads(path.read_text())
    assert loaded.to_dict() == json.loads(json.dumps(certificate.to_dict()))
    assert loaded.maxima.tobytes() == certificate.maxima.tobytes()
    assert loaded.bound == certificate.bound
    assert loaded.fit.xi == certificate.fit.xi
    assert loaded.statement == certificate.statement
    assert loaded.summary_table() == certificate.summary_table()
    assert not list((tmp_path / "out").glob("*.tmp"))
    (tmp_path / "bad.json").write_text('{"format": "other"}')
    with pytest.raises(ValueError, match="not an assay certificate"):
        Certificate.load(tmp_path / "bad.json")


def test_a_bounded_tail_states_its_end_point():
    certificate = certify(
        simple_problem(),
        DESIGN,
        key=jax.random.key(5),
        metric="bounded",
        blocks=150,
        block_size=100,
        holdout=0,
    )
    assert certificate.credibly_bounded
    assert certificate.soundness is None
    # the true end point is 1; a 97% upper confidence bound on it should not be far below or above
    assert 0.99 < certificate.endpoint_bound < 1.2
    # The end point is the model's extrapolation, never stated as a fact about every run.
    statement = certificate.statement
    assert "no run exceeds" not in statement.replace("not a guarantee that no run exceeds", "")
    assert (
        f"the fitted distribution's upper end point is at most {certificate.endpoint_bound:.3g}: "
        "a model extrapolation, not a guarantee that no run exceeds it"
    ) in statement
    # 150 blocks reach the order statistic; xi-hat near -1/2 is at the edge of regular ML
    assert certificate.stated.order is not None
    assert certificate.bound >= certificate.stated.order


def linear_problem():
    weights = (1.0, -2.0, 0.5, 1.5, -1.0)  # |a| = sqrt(8.5)
    return DesignProblem(
        DESIGN,
        exogenous={f"x{i}": dist.Normal(0.0, 1.0) for i in range(5)}
        | {"noise": dist.Uniform(0.0, 1.0)},
        simulate=lambda theta, phi: (
            theta[0] * sum(w * phi[f"x{i}"] for i, w in enumerate(weights)) + 3.0 * phi["noise"]
        ),
        cost=lambda trace: trace,
    ), math.sqrt(8.5)


def test_sensitivity_of_a_linear_function_finds_its_lipschitz_constant():
    problem, lipschitz = linear_problem()
    certificate = sensitivity(
        problem,
        DESIGN,
        key=jax.random.key(2),
        vary=[f"x{i}" for i in range(5)],
        nominal={"noise": 0.5},
        blocks=150,
        block_size=200,
        holdout=50,
    )
    assert certificate.kind == "sensitivity"
    assert certificate.vary == tuple(f"x{i}" for i in range(5))
    assert certificate.simulations == 2 * 200 * 200
    assert np.all(certificate.maxima <= lipschitz * (1 + 1e-12))
    assert np.all(certificate.holdout_maxima <= lipschitz * (1 + 1e-12))
    assert certificate.credibly_bounded
    assert abs(certificate.endpoint_bound - lipschitz) < 0.1 * lipschitz
    assert certificate.bound <= certificate.endpoint_bound
    statement = certificate.statement
    assert "pairs of runs" in statement
    assert "Lipschitz in (x0, x1, x2, x3, x4)" in statement
    assert f"end point is at most {certificate.endpoint_bound:.3g}" in statement
    assert "not a proof that cost∘S is Lipschitz" in statement
    assert certificate.provenance["slope_norm"] == (
        "Euclidean over the entries of x0, x1, x2, x3, x4, unweighted"
    )


def failing_problem():
    return DesignProblem(
        DESIGN,
        exogenous={"a": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: jnp.where(phi["a"] > 2.5, jnp.inf, theta[0] * phi["a"]),
        cost=lambda trace: trace,
    )


def test_failed_simulations_are_refused_or_make_the_bound_infinite(tmp_path):
    sizes = dict(key=jax.random.key(0), blocks=20, block_size=50, holdout=5)
    with pytest.raises(ValueError, match="nonfinite='inf'"):
        certify(failing_problem(), DESIGN, **sizes)
    certificate = certify(failing_problem(), DESIGN, nonfinite="inf", **sizes)
    assert certificate.failures > 0
    assert certificate.fit is None
    assert certificate.bound == math.inf
    assert all(value == math.inf for value in certificate.bounds.values())
    assert certificate.statement.startswith("No finite bound is certified")
    assert f"{certificate.failures:,} of 1,250 simulations" in certificate.statement
    loaded = Certificate.load(certificate.save(tmp_path / "failed.json"))
    assert loaded.bound == math.inf
    assert loaded.failed_blocks == certificate.failed_blocks
    assert "infinite" in loaded.summary_table()


def test_bad_arguments():
    problem = simple_problem()
    good = dict(key=jax.random.key(0), blocks=10, block_size=5, holdout=0)
    for change, match in [
        (dict(executor="ray"), "executor='ray' is not supported yet"),
        (dict(blocks=5), "blocks must be an integer >= 10"),
        (dict(holdout=-1), "holdout must be"),
        (dict(holdout=3), "holdout must be 0"),
        (dict(method="moments"), "method must be 'mle' or 'bayes'"),
        (dict(content=1.5), "content must be a number in"),
        (dict(confidence=0.0), "confidence must be a number in"),
        (dict(metric="speed"), "unknown metric"),
    ]:
        with pytest.raises(ValueError, match=match):
            certify(problem, DESIGN, **(good | change))
    with pytest.raises(ValueError, match="not exogenous names"):
        sensitivity(problem, DESIGN, vary=["c"], **good)
    # A misspelled option is named with the public function and the options it takes.
    for function in (certify, sensitivity):
        with pytest.raises(TypeError, match=rf"^{function.__name__}\(\) got an unexpected "):
            function(problem, DESIGN, **good, blokcs=20)
    with pytest.raises(TypeError, match=r"^block_maxima\(\) .* 'holdout'"):
        block_maxima(problem, DESIGN, key=jax.random.key(0), blocks=2, block_size=5, holdout=5)


def test_constant_maxima_state_the_order_statistic_or_no_bound():
    # A metric saturated at a limit: every block's maximum is the limit, no GEV can be fitted.
    problem = DesignProblem(
        DESIGN,
        exogenous={"a": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: jnp.minimum(theta[0] * phi["a"], -3.0),
        cost=lambda trace: trace,
    )
    few = certify(problem, DESIGN, key=jax.random.key(0), blocks=10, block_size=5, holdout=0)
    assert few.fit is None and few.bound is None
    assert few.statement.startswith("No bound is certified")
    assert "an atom" in few.statement and "too few" in few.statement
    many = certify(problem, DESIGN, key=jax.random.key(0), blocks=120, block_size=5, holdout=0)
    assert many.bound == -3.0 and many.stated.rule == "order"
    assert "at or below -3" in many.statement


@pytest.mark.parametrize(
    ("method", "fit_options"),
    [("bayes", {"chains": 2}), (Bayes(chains=2), None)],
    ids=["name-and-options", "value"],
)
def test_a_bayesian_fit_gets_a_key_derived_from_the_certificate_key(
    monkeypatch, method, fit_options
):
    seen = {}

    def spy(data, method="mle", *, key=None, **options):
        seen.update(method=method, key=key, options=options)
        return fit_gev(data, "mle")  # NUTS itself is tested with gev.py

    monkeypatch.setattr(from_maxima, "fit_gev", spy)
    result = certify(
        simple_problem(),
        DESIGN,
        key=jax.random.key(4),
        blocks=20,
        block_size=20,
        holdout=0,
        method=method,
        fit_options=fit_options,
    )
    expected = jax.random.key_data(jax.random.fold_in(jax.random.key(4), 2**32 - 1))
    assert seen["method"] == Bayes(chains=2)
    assert seen["options"] == {}
    np.testing.assert_array_equal(jax.random.key_data(seen["key"]), expected)
    assert result.provenance["fit_key_data"] == np.asarray(expected).tolist()
    assert result.provenance["method"] == "bayes"
    assert result.provenance["fit_options"] == {
        "chains": 2,
        "warmup": 1000,
        "draws": 2000,
        "target_accept": 0.95,
    }


def test_a_method_value_certifies_as_its_name(certificate):
    by_value = certify(
        simple_problem(),
        DESIGN,
        key=jax.random.key(3),
        blocks=80,
        block_size=50,
        holdout=40,
        method=MLE(),
    )
    assert by_value.bounds == certificate.bounds
    assert by_value.fit.to_dict() == certificate.fit.to_dict()
    assert by_value.provenance["method"] == certificate.provenance["method"] == "mle"
    assert by_value.provenance["fit_options"] == {}


@pytest.mark.parametrize(
    ("method", "fit_options", "message"),
    [
        (Bayes(), {"draws": 500}, "draws=500 was given beside method=Bayes("),
        ("mle", {"chains": 2}, "chains is an option of Bayes, not of 'mle'"),
        ("bayes", {"chains": 0}, "chains must be an integer >= 1, got 0"),
        (MLE, None, "got the class MLE: pass method=MLE()"),
    ],
)
def test_the_fit_method_is_checked_before_any_simulation(monkeypatch, method, fit_options, message):
    def refuse(*args, **kwargs):
        raise AssertionError("blocks were simulated before the fit method was checked")

    monkeypatch.setattr(certificate_module, "block_maxima", refuse)
    with pytest.raises(ValueError, match=re.escape(message)):
        certify(
            simple_problem(),
            DESIGN,
            key=jax.random.key(0),
            blocks=10,
            block_size=5,
            holdout=0,
            method=method,
            fit_options=fit_options,
        )


def test_a_saved_certificate_is_an_ordinary_file_with_nothing_left_beside_it(certificate, tmp_path):
    before = os.umask(0o022)
    try:
        path = certificate.save(tmp_path / "deep" / "certificate.json")
    finally:
        os.umask(before)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644  # not mkstemp's private 0600
    assert sorted(p.name for p in path.parent.iterdir()) == ["certificate.json"]
    assert path.read_text() == json.dumps(certificate.to_dict(), indent=1) + "\n"
