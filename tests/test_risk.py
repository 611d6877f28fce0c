"""assay.risk: the terms against independent references (numpy, the Rockafellar-Uryasev
minimum, finite differences), the default risk against the optimizer's objective to the bit,
composition, the text and table syntax, and the example of docs/risk.md."""

import functools
import itertools
import math
import operator
import random
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from jax.test_util import check_grads

import assay
from assay import risk as rk
from assay.problem import variance_regularized
from assay.risk import (
    DEFAULT,
    CVaR,
    Mean,
    Risk,
    Variance,
    cvar,
    from_variance_weight,
    mean,
    parse_risk,
    variance,
)

DOC = Path(__file__).resolve().parents[1] / "docs" / "risk.md"


def _costs(seed, n):
    return jnp.asarray(np.random.default_rng(seed).lognormal(size=n))


def _cvar_sorted(x, alpha):
    """The mean of the worst n (1 - alpha) values, the boundary value weighted fractionally."""
    worst = np.sort(np.asarray(x))[::-1]
    m = len(worst) * (1 - alpha)
    k = math.floor(m)
    return (worst[:k].sum() + (m - k) * worst[k]) / m


def _cvar_minimum(x, alpha):
    """min_t t + mean((x - t)+) / (1 - alpha): convex and piecewise linear, least at a value."""
    x = np.asarray(x)
    return min(t + np.maximum(x - t, 0.0).mean() / (1 - alpha) for t in x)


# --- the default risk is the optimizer's objective ------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 7, 512])
def test_mean_plus_variance_is_variance_regularized_to_the_bit(n):
    costs = _costs(n, n)
    for weight in [0.0, 0.1, 0.5, 1.0, 3.7, 1e-3]:
        risk = from_variance_weight(weight)

        def ours(c, risk=risk):
            return risk.evaluate({"cost": c})[0]

        def theirs(c, weight=weight):
            return variance_regularized(c, weight)[0]

        assert ours(costs) == theirs(costs)
        assert jax.jit(ours)(costs) == jax.jit(theirs)(costs)
        assert (jax.grad(ours)(costs) == jax.grad(theirs)(costs)).all()
    assert DEFAULT == from_variance_weight(0.1) == parse_risk("mean + 0.1*variance")


def test_terms_against_numpy():
    x = _costs(0, 9)
    e = _costs(1, 9)
    risk = mean() + 0.1 * variance() + 2.0 * cvar(0.75, metric="error") + variance("error")
    total, parts = risk.evaluate({"cost": x, "error": e, "unused": jnp.zeros(3)})
    expected = {
        "mean": np.mean(x),
        "variance": np.var(x, ddof=1),
        "variance(error)": np.var(e, ddof=1),
        "cvar(0.75, error)": _cvar_sorted(e, 0.75),
    }
    assert list(parts) == ["mean", "variance", "variance(error)", "cvar(0.75, error)"]
    np.testing.assert_allclose([parts[t] for t in expected], list(expected.values()), rtol=1e-13)
    weights = {"mean": 1.0, "variance": 0.1, "variance(error)": 1.0, "cvar(0.75, error)": 2.0}
    np.testing.assert_allclose(total, sum(weights[t] * expected[t] for t in expected), rtol=1e-13)
    np.testing.assert_allclose(Variance()(x), expected["variance"], rtol=1e-13)
    assert Variance()(jnp.array([4.0])) == 0.0


# --- CVaR -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("n", "alpha"), [(10, 0.9), (10, 0.75), (100, 0.99), (512, 0.99), (512, 0.5), (37, 0.123)]
)
def test_exact_cvar_is_both_reference_forms(n, alpha):
    x = _costs(n, n)
    value = CVaR(alpha)(x)
    # Both references sum n values of size ~1e1 in float64: agreement to 1e-12 is rounding.
    np.testing.assert_allclose(value, _cvar_sorted(x, alpha), rtol=1e-12)
    np.testing.assert_allclose(value, _cvar_minimum(x, alpha), rtol=1e-12)


def test_exact_cvar_edges():
    x = jnp.arange(1.0, 11.0)
    assert CVaR(0.9)(x) == 10.0  # a tail of exactly one run is the worst run
    assert CVaR(0.95, smooth=None).tail_runs(20) == 1.0
    assert CVaR(0.8)(x) == 9.5
    np.testing.assert_allclose(CVaR(0.75)(x), (10 + 9 + 0.5 * 8) / 2.5, rtol=1e-15)
    np.testing.assert_allclose(CVaR(1e-9)(x), 5.5, rtol=1e-9)  # alpha -> 0: the mean
    assert CVaR(0.5)(jnp.full(6, 3.0)) == 3.0  # constant data


def test_exact_cvar_gradient_matches_finite_differences():
    x = _costs(3, 64)
    gaps = np.diff(np.sort(np.asarray(x))).min()
    h = gaps / 10  # no step crosses a tie: the function is linear on the whole stencil
    risk = cvar(0.9) + 0.5 * cvar(0.97)

    def total(v):
        return risk.evaluate({"cost": v})[0]

    gradient = jax.grad(total)(x)
    rng = np.random.default_rng(0)
    for _ in range(3):
        direction = jnp.asarray(rng.normal(size=64))
        fd = (total(x + h * direction) - total(x - h * direction)) / (2 * h)
        # Linear along the stencil, so the error is the rounding of the values: eps * |f| / h.
        tolerance = 10 * np.finfo(float).eps * float(total(x)) / h
        np.testing.assert_allclose(gradient @ direction, fd, atol=tolerance)
    # The weights of the tail: 1/m on the worst k, (m - k)/m on the next, zero elsewhere.
    m = 64 * 0.1
    g = np.asarray(jax.grad(CVaR(0.9))(x))[np.argsort(-np.asarray(x))]
    np.testing.assert_allclose(g[:6], 1 / m, rtol=1e-14)
    np.testing.assert_allclose(g[6], (m - 6) / m, rtol=1e-13)
    assert (g[7:] == 0).all()


@pytest.mark.parametrize("tau", [1e-3, 0.05, 1.0])
@pytest.mark.parametrize(("n", "alpha"), [(50, 0.9), (512, 0.99), (8, 0.5)])
def test_smooth_cvar_bound(n, alpha, tau):
    x = _costs(n + 1, n)
    exact = float(CVaR(alpha)(x))
    smooth = float(CVaR(alpha, smooth=tau)(x))
    rounding = 1e-12 * max(abs(exact), 1.0)
    assert exact - rounding <= smooth <= exact + tau * math.log(2) / (1 - alpha) + rounding


def test_smooth_cvar_decreases_to_the_exact_one_with_tau():
    # tau * softplus(z / tau) increases with tau for every z, so the smooth CVaR (a minimum of
    # a sum of them) does too, down to the exact CVaR; a fractional tail (9.4 runs) puts the
    # exact minimizer at a kink, where the gap closes linearly in tau.
    x = _costs(5, 200)
    exact = float(CVaR(0.953)(x))
    taus = [1e-1, 1e-2, 1e-3, 1e-4]
    gaps = [float(CVaR(0.953, smooth=tau)(x)) - exact for tau in taus]
    rounding = 1e-13 * exact
    assert all(later <= earlier + rounding for earlier, later in itertools.pairwise(gaps))
    assert all(
        -rounding <= gap <= tau * math.log(2) / 0.047 for gap, tau in zip(gaps, taus, strict=True)
    )
    assert gaps[-1] < 1e-3 * gaps[0]


def test_smooth_cvar_gradients():
    x = _costs(7, 40)
    check_grads(jax.jit(CVaR(0.9, smooth=0.1)), (x,), order=1, modes=("fwd", "rev"))
    risk = mean() + 0.3 * variance("error") + 2.0 * cvar(0.8, metric="error", smooth=0.05)
    values = {"cost": x, "error": _costs(8, 40)}
    check_grads(jax.jit(lambda v: risk.evaluate(v)[0]), (values,), order=1, modes=("rev",))


def test_evaluate_runs_under_jit_with_the_risk_static():
    risk = mean() + 0.1 * variance() + cvar(0.9, smooth=0.01) + cvar(0.9, metric="e")
    values = {"cost": _costs(0, 30), "e": _costs(1, 30)}
    evaluate = jax.jit(lambda r, v: r.evaluate(v), static_argnums=0)
    total, parts = evaluate(risk, values)
    eager_total, eager_parts = risk.evaluate(values)
    np.testing.assert_allclose(total, eager_total, rtol=1e-14)
    assert parts.keys() == eager_parts.keys()
    for text in parts:
        np.testing.assert_allclose(parts[text], eager_parts[text], rtol=1e-14)


def test_float32_values_keep_their_dtype():
    x = _costs(0, 20).astype(jnp.float32)
    total, parts = (mean() + 0.1 * variance() + cvar(0.9) + cvar(0.9, smooth=0.1)).evaluate(
        {"cost": x}
    )
    assert total.dtype == jnp.float32
    assert all(value.dtype == jnp.float32 for value in parts.values())


# --- composition ----------------------------------------------------------------------------


def test_composition():
    risk = mean() + 0.1 * variance() + 2.0 * cvar(0.99, metric="max_estimation_error")
    assert str(risk) == "mean + 0.1*variance + 2*cvar(0.99, max_estimation_error)"
    assert mean() + variance() == variance() + mean()
    assert str(variance() * 3 + mean("b") + mean()) == "mean + mean(b) + 3*variance"
    assert mean() + mean() == 2 * mean()
    assert (0.5 * (mean() + variance())).terms == ((0.5, Mean()), (0.5, Variance()))
    assert np.float64(2.0) * mean() == mean() * 2 == 2 * mean()
    assert (0 * variance() + mean()).terms == ((1.0, Mean()), (0.0, Variance()))
    assert cvar(0.9, smooth=0.1) != cvar(0.9) and cvar(0.9) == cvar(0.9, "cost")
    assert len({DEFAULT, mean() + 0.1 * variance(), mean()}) == 2  # hashable, by value
    assert risk.metrics == ("cost", "max_estimation_error")
    assert Risk(((0.1, Variance()), (1, Mean()))) == DEFAULT


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: cvar(1.0), r"alpha must be in \(0, 1\), got 1.0: cvar\(0.99\)"),
        (lambda: cvar(0.0), r"alpha must be in \(0, 1\)"),
        (lambda: cvar(math.nan), r"alpha must be finite"),
        (lambda: cvar("0.9"), r"alpha must be a real number, got '0.9' \(str\)"),
        (lambda: cvar(0.9, smooth=0.0), r"smooth must be a positive temperature"),
        (lambda: -1 * mean(), r"weight must be >= 0, got -1: a risk is a sum of penalties"),
        (lambda: math.inf * mean(), r"weight must be finite"),
        (lambda: 1e308 * mean() + 1e308 * mean(), r"weight must be finite"),
        (lambda: mean() * "2", r"multiplied only by a number .*got '2' \(str\)"),
        (lambda: True * mean(), r"multiplied only by a number"),
        (lambda: mean() * mean(), r"multiplied only by a number"),
        (lambda: mean() + 1.0, r"added only to a risk .*got 1.0 \(float\)"),
        (lambda: 1 + mean(), r"added only to a risk"),
        (lambda: mean() - variance(), r"cannot be subtracted"),
        (lambda: mean(""), r"metric must be the name of a metric, .*got ''"),
        (lambda: variance(3), r"metric must be the name of a metric"),
        (lambda: cvar(0.9, metric="a-b"), r"got 'a-b'"),
        (lambda: Risk(()), r"at least one term: start from assay.risk.mean\(\)"),
        (lambda: Risk(((1.0, "mean"),)), r"\(weight, term\) pairs"),
        (lambda: Risk(Mean()), r"a tuple of \(weight, term\) pairs"),
    ],
)
def test_bad_risks_say_what_to_write(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_check_against_a_problem():
    problem = assay.DesignProblem(
        jnp.array([0.0]),
        exogenous={"target": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: theta[0] - phi["target"],
        cost=lambda error: error**2,
    ).with_metrics(magnitude=jnp.abs)
    (mean() + cvar(0.9, metric="magnitude")).check(problem)
    with pytest.raises(ValueError, match=r"'clearance'.*its metrics are \['cost', 'magnitude'\]"):
        (mean() + variance("clearance")).check(problem)


def test_sample_sizes():
    risk = mean() + cvar(0.99) + cvar(0.9, metric="e")
    assert risk.tail_runs(512) == {"cvar(0.99)": 5.12, "cvar(0.9, e)": 51.2}
    assert mean().tail_runs(10) == {}
    risk.check_samples(100)  # exactly one run in the worst 1%
    with pytest.raises(ValueError, match=r"cvar\(0.99\) of 99 samples: .*at least 100 samples"):
        risk.check_samples(99)
    assert CVaR(0.999).samples_needed() == 1000 and CVaR(0.3).samples_needed() == 2


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"cost": jnp.ones(4)}, r"reads the metric 'e'; values has \['cost'\]"),
        (
            {"cost": jnp.ones(4), "e": jnp.ones((4, 2))},
            r"'e' must have shape \(N,\), got shape .4, 2.",
        ),
        ({"cost": jnp.ones(4), "e": jnp.ones(5)}, r"lengths \{'cost': 4, 'e': 5\}"),
        ({"cost": jnp.ones(4), "e": jnp.ones(4)}, r"cvar\(0.9, e\) of 4 samples.*at least 10"),
    ],
)
def test_evaluate_refuses_bad_values(values, message):
    with pytest.raises(ValueError, match=message):
        (mean() + cvar(0.9, metric="e")).evaluate(values)


# --- text and tables ------------------------------------------------------------------------


def test_parse_examples():
    expected = mean() + 0.1 * variance() + 2.0 * cvar(0.99, metric="max_estimation_error")
    assert parse_risk("mean + 0.1*variance + 2*cvar(0.99, max_estimation_error)") == expected
    assert parse_risk(" cvar( 0.99 ,max_estimation_error )*2+variance * .1+mean(cost)") == expected
    assert parse_risk("cvar(0.9, smooth=1e-3)") == cvar(0.9, smooth=0.001)
    assert parse_risk("cvar(0.9, e, smooth=0.5) + mean(e)") == cvar(0.9, "e", 0.5) + mean("e")
    assert parse_risk("mean + mean") == 2 * mean()
    assert parse_risk("0*variance + mean") == from_variance_weight(0)


def _random_risk(rng: random.Random) -> Risk:
    terms = []
    for _ in range(rng.randint(1, 5)):
        metric = rng.choice(["cost", "error", "smooth", "mean", "max_estimation_error"])
        kind = rng.choice(["mean", "variance", "cvar"])
        if kind == "cvar":
            smooth = rng.choice([None, rng.lognormvariate(-3, 2)])
            term = cvar(rng.uniform(1e-6, 1 - 1e-6), metric, smooth)
        else:
            term = mean(metric) if kind == "mean" else variance(metric)
        weight = rng.choice([0.0, 1.0, 0.1, 2, rng.uniform(0, 10), rng.lognormvariate(0, 20)])
        terms.append(weight * term)
    return functools.reduce(operator.add, terms)


def test_text_and_table_round_trip_random_risks():
    rng = random.Random(0)
    for _ in range(200):
        risk = _random_risk(rng)
        assert parse_risk(str(risk)) == risk, str(risk)
        assert Risk.from_table(risk.to_table()) == risk, risk.to_table()


@pytest.mark.parametrize(
    ("text", "column", "expected", "found"),
    [
        ("mean + 0.1 variance", 12, "'*' after a weight (0.1*variance)", "the name 'variance'"),
        ("mean - variance", 6, "'*', '+' or end of text", "'-'"),
        ("2*mean*3", 7, "'+' or end of text", "'*'"),
        ("mean +", 7, "a term (mean, variance or cvar(alpha))", "end of text"),
        ("avg", 1, "a term (mean, variance or cvar(alpha))", "the name 'avg'"),
        ("cvar", 5, "'(' (cvar takes its level: cvar(0.99))", "end of text"),
        ("cvar(1.5)", 6, "alpha, a number in (0, 1)", "the number '1.5'"),
        ("cvar(e)", 6, "alpha, a number in (0, 1)", "the name 'e'"),
        ("cvar(0.9 e)", 10, "',' or ')'", "the name 'e'"),
        ("cvar(0.9, 2)", 11, "a metric name or smooth=tau", "the number '2'"),
        ("cvar(0.9, e, tau=1)", 14, "smooth=tau", "the name 'tau'"),
        ("cvar(0.9, smooth=0)", 18, "a temperature (a finite number > 0)", "the number '0'"),
        ("cvar(0.9, smooth=0.1, e)", 21, "')'", "','"),
        ("mean(1)", 6, "a metric name", "the number '1'"),
        ("variance(e", 11, "')'", "end of text"),
        ("1e999*mean", 1, "a finite weight", "the number '1e999'"),
        ("mean # comment", 6, "'*', '+' or end of text", "'#'"),
        ("", 1, "a term (mean, variance or cvar(alpha))", "end of text"),
    ],
)
def test_parse_errors_point_at_the_column(text, column, expected, found):
    with pytest.raises(ValueError) as error:
        parse_risk(text)
    first, line, caret = str(error.value).split("\n")
    assert first == f"expected {expected} at column {column}, found {found}:"
    assert line == f"    {text}"
    assert caret == " " * (4 + column - 1) + "^"


def test_parse_error_on_a_later_line():
    with pytest.raises(ValueError, match=r"at line 2, column 3, found '-'.*\n    \+ -\n      \^"):
        parse_risk("mean\n+ -")
    with pytest.raises(ValueError, match=r"must be a string, got Risk"):
        parse_risk(DEFAULT)


def test_tables():
    table = {"mean": 1.0, "variance": 0.1, "cvar(0.99, max_estimation_error)": 2}
    risk = Risk.from_table(table)
    assert risk == mean() + 0.1 * variance() + 2 * cvar(0.99, metric="max_estimation_error")
    assert risk.to_table() == {"mean": 1.0, "variance": 0.1, "cvar(0.99, max_estimation_error)": 2}
    assert DEFAULT.to_table() == {"mean": 1.0, "variance": 0.1}


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({}, r"a \[risk\] table maps terms to weights"),
        ({"mean": "1"}, r"\[risk\] 'mean': a risk's weight must be a real number"),
        ({"cvar(0.99)": -1.0}, r"\[risk\] 'cvar\(0.99\)': a risk's weight must be >= 0"),
        ({"cvar(2)": 1.0}, r"\[risk\] 'cvar\(2\)': expected alpha, a number in \(0, 1\)"),
        ({"2*mean": 1.0}, r"\[risk\] '2\*mean': expected a term"),
        ({"mean + variance": 1.0}, r"expected end of text \(a key is one term"),
        ({"mean": 1.0, "mean(cost)": 2.0}, r"'mean' and 'mean\(cost\)' are the same term"),
        ({1: 1.0}, r"\[risk\] keys are terms such as 'mean', got 1"),
    ],
)
def test_bad_tables_name_the_key(table, message):
    with pytest.raises(ValueError, match=message):
        Risk.from_table(table)


def test_every_public_function_and_class_has_an_example():
    for name in rk.__all__:
        value = getattr(rk, name)
        assert isinstance(value, Risk) or ">>>" in (value.__doc__ or ""), name


# --- the user page --------------------------------------------------------------------------


def _examples():
    """Each python block of docs/risk.md with the output block that follows it."""
    text = DOC.read_text(encoding="utf-8")
    return re.findall(r"```python\n(.*?)```\s*```\n(.*?)^```", text, re.S | re.M)


def test_the_page_has_its_examples():
    assert len(_examples()) == 2


@pytest.mark.parametrize("index", range(2))
def test_the_docs_examples_print_what_the_page_says(capsys, index):
    code, printed = _examples()[index]
    exec(compile(code, str(DOC), "exec"), {"__name__": "docs"})
    assert capsys.readouterr().out == printed
