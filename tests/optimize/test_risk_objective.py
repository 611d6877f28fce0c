"""The optimizer minimizes a risk (`assay.risk`): exact optima, every method, history, resume."""

import logging

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

import assay
from assay.objective import make_value_and_grad
from assay.optimize import HELD_OUT_FOLD
from assay.risk import DEFAULT, cvar, mean, parse_risk, variance
from assay.runs import history_csv


def linear_noise_problem(**overrides):
    """J = (θ - 1)^2 + θ φ with φ ~ N(0, 1), θ >= 0; the metric `exposure` is θ φ.

    For θ > 0 the runs rank by φ whatever θ, so on a sample set the CVaR of J is
    (θ - 1)^2 + θ CVaR(φ) and that of the exposure θ CVaR(φ): the optima are in closed form.
    """
    arguments = dict(
        exogenous={"phi": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: {"theta": theta[0], "phi": phi["phi"]},
        cost=lambda t: (t["theta"] - 1.0) ** 2 + t["theta"] * t["phi"],
        metrics={"exposure": lambda t: t["theta"] * t["phi"]},
        lower=jnp.array([0.0]),
    )
    arguments.update(overrides)
    return assay.DesignProblem(jnp.array([0.5]), **arguments)


def sample_statistics(problem, key, samples, alpha):
    phi = problem.sample_exogenous(key, samples)["phi"]
    tail = float(cvar(alpha).evaluate({"cost": phi})[0])
    return float(np.mean(np.asarray(phi))), tail


def test_the_default_risk_is_the_variance_weight_shorthand_to_the_bit(key):
    problem = linear_noise_problem()
    runs = [
        assay.optimize(problem, key=key, samples=64),
        assay.optimize(problem, key=key, samples=64, variance_weight=0.1),
        assay.optimize(problem, key=key, samples=64, risk=DEFAULT),
        assay.optimize(problem, key=key, samples=64, risk="mean + 0.1*variance"),
    ]
    for run in runs[1:]:
        np.testing.assert_array_equal(run.design, runs[0].design)
        assert run.objective == runs[0].objective
        assert run.settings == runs[0].settings
    assert runs[0].risk == "mean + 0.1*variance"
    assert runs[0].settings["variance_weight"] == 0.1
    assert runs[0].terms == {"mean": runs[0].mean, "variance": runs[0].variance}
    assert runs[0].held_out is None  # no tail term, nothing to hold out


@pytest.mark.parametrize("gradient", ["ad", "fd"])
def test_cvar_of_the_cost_reaches_its_closed_form_optimum(key, gradient):
    # objective = (1 + w)(θ - 1)^2 + θ (mean φ + w CVaR φ): θ* = 1 - (mean + w CVaR) / (2 (1 + w)).
    problem = linear_noise_problem()
    weight, alpha = 2.0, 0.9
    result = assay.optimize(
        problem, key=key, samples=512, risk=mean() + weight * cvar(alpha), gradient=gradient
    )
    assert result.status == "converged", result.message
    phi_mean, phi_tail = sample_statistics(problem, key, 512, alpha)
    exact = 1.0 - (phi_mean + weight * phi_tail) / (2.0 * (1.0 + weight))
    # A quadratic in θ: L-BFGS-B's default tolerance leaves the same 1e-6 as eq. 2's optimum.
    assert float(result.design[0]) == pytest.approx(exact, abs=1e-6)
    theta = float(result.design[0])
    assert result.terms["cvar(0.9)"] == pytest.approx((theta - 1) ** 2 + theta * phi_tail)


def test_cvar_of_a_metric_other_than_the_cost(key):
    # objective = (θ - 1)^2 + θ mean φ + w θ CVaR φ: θ* = 1 - (mean φ + w CVaR φ) / 2.
    problem = linear_noise_problem()
    risk = mean() + 0.5 * cvar(0.9, metric="exposure")
    result = assay.optimize(problem, key=key, samples=512, risk=risk)
    phi_mean, phi_tail = sample_statistics(problem, key, 512, 0.9)
    assert float(result.design[0]) == pytest.approx(1.0 - (phi_mean + 0.5 * phi_tail) / 2, abs=1e-6)
    assert list(result.terms) == ["mean", "cvar(0.9, exposure)"]
    assert result.risk == "mean + 0.5*cvar(0.9, exposure)"
    assert result.settings["risk"] == result.risk and result.settings["variance_weight"] is None


def test_a_tail_is_also_measured_on_held_out_draws(key):
    problem = linear_noise_problem()
    result = assay.optimize(problem, key=key, samples=256, risk=mean() + cvar(0.95))
    fresh = problem.sample_exogenous(jax.random.fold_in(key, HELD_OUT_FOLD), 256)
    for label, design in [("initial", problem.design), ("optimized", result.design)]:
        costs = problem.evaluate(design, fresh)
        expected = float(cvar(0.95).evaluate({"cost": costs})[0])
        assert result.held_out[label]["cvar(0.95)"] == pytest.approx(expected, rel=1e-12)
        assert result.held_out[label]["mean"] == pytest.approx(float(costs.mean()), rel=1e-12)
    # Other draws: the held-out tail is not the in-sample one.
    assert result.held_out["optimized"]["cvar(0.95)"] != result.terms["cvar(0.95)"]


def test_history_keeps_each_term_per_iteration(key, caplog):
    problem = linear_noise_problem()
    with caplog.at_level(logging.INFO, logger="assay.optimize"):
        result = assay.optimize(
            problem, key=key, samples=128, risk=mean() + 0.1 * variance() + cvar(0.9, "exposure")
        )
    assert result.history
    last = result.history[-1]
    tail = last.terms["cvar(0.9, exposure)"]
    assert f"iteration {last.iteration}: " in caplog.text
    assert f"variance {last.variance:.6g}, cvar(0.9, exposure) {tail:.6g})" in caplog.text
    for record in result.history:
        assert list(record.terms) == ["mean", "variance", "cvar(0.9, exposure)"]
        assert record.terms["mean"] == record.mean
    header = history_csv(result.history).splitlines()[0]
    assert header.endswith(',elapsed,"cvar(0.9, exposure)"')
    assert history_csv(assay.optimize(problem, key=key, samples=8).history).splitlines()[0] == (
        "iteration,objective,mean,variance,gradient_norm,evaluations,elapsed"
    )


@pytest.mark.parametrize("method", ["L-BFGS-B", "SLSQP", "trust-constr", "adam"])
def test_every_method_minimizes_the_risk_it_is_given(key, method):
    problem = linear_noise_problem()
    risk = mean() + cvar(0.8)
    result = assay.optimize(problem, key=key, samples=64, risk=risk, method=method)
    phis = problem.sample_exogenous(key, 64)
    value, terms = risk.evaluate({"cost": problem.evaluate(result.design, phis)})
    assert result.objective == pytest.approx(float(value), rel=1e-12)
    assert result.terms == pytest.approx({k: float(v) for k, v in terms.items()}, rel=1e-12)
    assert result.objective < result.initial_objective


def test_fd_and_ad_gradients_of_a_tail_risk_agree(key):
    problem = linear_noise_problem()
    phis = problem.sample_exogenous(key, 128)
    flat = jnp.array([0.3])
    risk = mean() + 2.0 * cvar(0.9, metric="exposure")
    _, ad, _ = make_value_and_grad(problem, risk, "ad")(flat, phis)
    _, fd, _ = make_value_and_grad(problem, risk, "fd")(flat, phis)
    # The objective is quadratic in θ: a central difference is exact up to rounding (1e-10).
    np.testing.assert_allclose(fd, ad, rtol=1e-8)


def test_resume_with_a_tail_risk_equals_an_uninterrupted_run(rosenbrock, key, tmp_path):
    risk = mean() + cvar(0.75)
    uninterrupted = assay.optimize(rosenbrock(), key=key, samples=16, risk=risk)
    assert uninterrupted.iterations > 5

    def interrupt(record):
        if record.iteration == 4:
            raise KeyboardInterrupt

    checkpoint = tmp_path / "run.npz"
    stopped = assay.optimize(
        rosenbrock(), key=key, samples=16, risk=risk, checkpoint=checkpoint, callback=interrupt
    )
    assert stopped.status == "interrupted"
    resumed = assay.optimize(rosenbrock(), key=key, samples=16, risk=risk, checkpoint=checkpoint)
    np.testing.assert_array_equal(resumed.design, uninterrupted.design)
    assert resumed.terms == uninterrupted.terms
    assert [r.terms for r in resumed.history] == [r.terms for r in uninterrupted.history]
    with pytest.raises(ValueError, match=r"another run.*risk"):
        assay.optimize(rosenbrock(), key=key, samples=16, risk=mean(), checkpoint=checkpoint)


def test_a_checkpoint_written_before_risks_still_resumes(rosenbrock, key, tmp_path):
    checkpoint = tmp_path / "run.npz"
    finished = assay.optimize(rosenbrock(), key=key, samples=16, checkpoint=checkpoint)
    with np.load(checkpoint) as saved:
        old = {name: saved[name] for name in saved.files}
    assert old["scalars"].shape[1] == 5  # objective, mean, variance, then the two terms
    old["scalars"] = old["scalars"][:, :3]  # what an older assay wrote
    np.savez(checkpoint, **old)
    replayed = assay.optimize(rosenbrock(), key=key, samples=16, checkpoint=checkpoint)
    np.testing.assert_array_equal(replayed.design, finished.design)
    assert replayed.terms == finished.terms
    assert replayed.evaluations == finished.evaluations


def test_bad_risks_are_refused_before_any_simulation(key):
    simulated = []

    def simulate(theta, phi):
        simulated.append(1)
        return {"theta": theta[0], "phi": phi["phi"]}

    problem = linear_noise_problem(
        simulate=simulate,
        metrics={
            "exposure": lambda t: t["theta"] * t["phi"],
            "both": lambda t: jnp.stack([t["theta"], t["phi"]]),
        },
    )
    cases = [
        ({"risk": mean(), "variance_weight": 0.1}, "give risk or variance_weight, not both"),
        ({"risk": cvar(0.99, metric="clearance")}, "reads the metric 'clearance'"),
        ({"risk": cvar(0.99), "samples": 50}, r"tail holds 0\.5 runs"),
        ({"risk": "mean + 0.1*variance", "samples": 1}, "needs samples >= 2"),
        ({"risk": "mean + * cvar(0.9)"}, "column"),
        ({"risk": 0.1}, r"risk must be an assay\.risk\.Risk"),
        ({"variance_weight": -1.0}, "variance_weight must be a finite number >= 0"),
    ]
    for arguments, message in cases:
        with pytest.raises(ValueError, match=message):
            assay.optimize(problem, key=key, **{"samples": 64, **arguments})
    assert simulated == []
    with pytest.raises(
        ValueError, match=r"metric 'both' \(read by the risk\) must return a scalar"
    ):
        assay.optimize(problem, key=key, samples=64, risk=mean() + cvar(0.9, metric="both"))
    with pytest.raises(ValueError, match="alpha"):
        cvar(1.5)
    with pytest.raises(ValueError, match=">= 0"):
        mean() + -0.1 * variance()
    with pytest.raises(ValueError, match="column 6"):
        parse_risk("mean - 0.1*variance")
