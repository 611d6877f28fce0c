import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from jax.test_util import check_grads

import assay
from assay.objective import make_value_and_grad
from assay.risk import DEFAULT

STANDARD_NORMAL = {"phi": dist.Normal(0.0, 1.0)}


def linear_noise_problem(**overrides):
    """J = (θ - 1)^2 + θ φ with φ ~ N(0, 1): the robust optimum is θ = 1 / (1 + λ)."""
    arguments = dict(
        exogenous=STANDARD_NORMAL,
        simulate=lambda theta, phi: {"theta": theta[0], "phi": phi["phi"]},
        cost=lambda t: (t["theta"] - 1.0) ** 2 + t["theta"] * t["phi"],
    )
    arguments.update(overrides)
    return assay.DesignProblem(jnp.array([0.0]), **arguments)


def saa_optimum(phis, weight):
    # d/dθ [mean((θ-1)^2 + θφ) + λ θ^2 s^2] = 2(θ - 1) + φ̄ + 2λθ s^2 = 0.
    phi = np.asarray(phis["phi"])
    return (1.0 - phi.mean() / 2.0) / (1.0 + weight * phi.var(ddof=1))


@pytest.mark.parametrize("weight", [0.0, 1.0])
@pytest.mark.parametrize("gradient", ["ad", "fd"])
def test_variance_regularized_optimum(key, weight, gradient):
    problem = linear_noise_problem()
    result = assay.optimize(
        problem, key=key, samples=512, variance_weight=weight, gradient=gradient
    )
    assert result.status == "converged", result.message
    exact = saa_optimum(problem.sample_exogenous(key, 512), weight)
    assert float(result.design[0]) == pytest.approx(exact, abs=1e-6)
    # Against the population optimum 1 / (1 + λ): the sample mean of 512 standard normals has
    # standard deviation 0.044, which moves θ by half that; 4 standard deviations is 0.09.
    assert float(result.design[0]) == pytest.approx(1.0 / (1.0 + weight), abs=0.09)
    assert result.objective < result.initial_objective


def test_tracking_a_random_target_finds_its_mean(key):
    problem = assay.DesignProblem(
        jnp.array([0.0]),
        exogenous={"phi": dist.Normal(2.0, 0.5)},
        simulate=lambda theta, phi: theta[0] - phi["phi"],
        cost=lambda error: error**2,
    )
    result = assay.optimize(problem, key=key, samples=512, variance_weight=0.1)
    # The optimum of the sample problem is the sample mean, within 4 * 0.5 / sqrt(512) of 2.
    assert float(result.design[0]) == pytest.approx(2.0, abs=4 * 0.5 / np.sqrt(512))


def test_active_bound(key):
    problem = linear_noise_problem(upper=jnp.array([0.4]))
    result = assay.optimize(problem, key=key, samples=256, variance_weight=0.0)
    assert float(result.design[0]) == pytest.approx(0.4, abs=1e-9)


@pytest.mark.parametrize("method", ["SLSQP", "trust-constr"])
def test_active_constraint(key, method):
    problem = linear_noise_problem(constraints=lambda theta: jnp.array([0.3 - theta[0]]))
    result = assay.optimize(
        problem,
        key=key,
        samples=256,
        variance_weight=1.0,
        method=method,
        tolerance=1e-10,
        max_iterations=1000,
    )
    # trust-constr is an interior-point method: it stops strictly inside the feasible set, at a
    # distance set by its barrier parameter (observed 5e-5 here); SLSQP lands on the constraint.
    tolerance = 1e-4 if method == "trust-constr" else 1e-8
    assert float(result.design[0]) <= 0.3 + 1e-8
    assert float(result.design[0]) == pytest.approx(0.3, abs=tolerance)


def test_adam_with_projection_and_resampling(key):
    problem = linear_noise_problem(lower=jnp.array([-1.0]), upper=jnp.array([0.4]))
    result = assay.optimize(
        problem,
        key=key,
        samples=64,
        variance_weight=0.0,
        method="adam",
        learning_rate=0.05,
        max_iterations=200,
        resample=True,
    )
    assert float(result.design[0]) == pytest.approx(0.4, abs=1e-9)
    assert result.iterations == 200


def test_ad_gradient_matches_finite_differences(rosenbrock, key):
    problem = rosenbrock()
    phis = problem.sample_exogenous(key, 32)
    flat = jnp.array([0.3, -0.4])
    _, ad, _ = make_value_and_grad(problem, DEFAULT, "ad")(flat, phis)
    _, fd, _ = make_value_and_grad(problem, DEFAULT, "fd")(flat, phis)
    np.testing.assert_allclose(fd, ad, rtol=1e-6)
    check_grads(lambda x: problem.objective(x, phis, 0.1), (flat,), order=2, modes=("rev",))


def test_same_key_gives_identical_bits(rosenbrock, key):
    first = assay.optimize(rosenbrock(), key=key, samples=16)
    second = assay.optimize(rosenbrock(), key=key, samples=16)
    assert np.array_equal(first.design, second.design)
    assert first.objective == second.objective
    assert [r.objective for r in first.history] == [r.objective for r in second.history]


def test_resume_from_checkpoint_equals_uninterrupted_run(rosenbrock, key, tmp_path):
    uninterrupted = assay.optimize(rosenbrock(), key=key, samples=16)
    assert uninterrupted.iterations > 10

    def interrupt(record):
        if record.iteration == 5:
            raise KeyboardInterrupt

    checkpoint = tmp_path / "run.npz"
    stopped = assay.optimize(
        rosenbrock(), key=key, samples=16, checkpoint=checkpoint, callback=interrupt
    )
    assert stopped.status == "interrupted"
    assert checkpoint.exists()
    assert stopped.objective <= stopped.initial_objective

    with np.load(checkpoint) as saved:
        first_seconds = saved["seconds"]
    resumed = assay.optimize(rosenbrock(), key=key, samples=16, checkpoint=checkpoint)
    assert np.array_equal(resumed.design, uninterrupted.design)
    assert resumed.objective == uninterrupted.objective
    assert resumed.iterations == uninterrupted.iterations
    # The replayed evaluations keep the times they took, and the resumed run counts them.
    with np.load(checkpoint) as saved:
        seconds = saved["seconds"]
    assert np.all(first_seconds > 0)
    np.testing.assert_array_equal(seconds[: first_seconds.size], first_seconds)
    assert resumed.run_time >= seconds.sum()
    assert resumed.history[4].elapsed >= first_seconds[: resumed.history[4].evaluations].sum()


def test_checkpoint_of_another_run_is_refused(rosenbrock, key, tmp_path):
    checkpoint = tmp_path / "run.npz"
    assay.optimize(rosenbrock(), key=key, samples=16, checkpoint=checkpoint)
    with pytest.raises(ValueError, match="another run"):
        assay.optimize(rosenbrock(), key=key, samples=32, checkpoint=checkpoint)


def test_objective_and_gradient_compile_once(key):
    traces = []

    def simulate(theta, phi):
        traces.append(1)
        return theta * (1.0 + phi["phi"])

    problem = assay.DesignProblem(
        jnp.array([-1.2, 1.0]),
        exogenous={"phi": dist.Normal(0.0, 0.1)},
        simulate=simulate,
        cost=lambda x: (1.0 - x[0]) ** 2 + 100.0 * (x[1] - x[0] ** 2) ** 2,
    )
    result = assay.optimize(problem, key=key, samples=16)
    assert result.evaluations > 20
    # One trace checks the cost's shape; one compiles the objective and its gradient.
    assert len(traces) == 2


def test_callback_can_stop_the_run(rosenbrock, key):
    result = assay.optimize(
        rosenbrock(), key=key, samples=16, callback=lambda record: record.iteration >= 3
    )
    assert result.status == "stopped"
    assert result.iterations == 3
    assert [r.iteration for r in result.history] == [1, 2, 3]


def test_result_fields(rosenbrock, key):
    result = assay.optimize(rosenbrock(), key=key, samples=16, max_iterations=5)
    assert result.status == "max_iterations"
    assert not result.success
    assert result.iterations == 5
    assert result.design.shape == (2,)
    assert result.compile_time > 0 and result.run_time >= result.compile_time
    record = result.history[-1]
    assert record.objective == pytest.approx(result.objective)
    assert record.gradient_norm > 0


def test_non_finite_cost_names_iteration_design_and_samples(key):
    problem = assay.DesignProblem(
        jnp.array([0.5]),
        exogenous=STANDARD_NORMAL,
        simulate=lambda theta, phi: theta[0] + phi["phi"],
        cost=lambda x: jnp.log(x),
    )
    with pytest.raises(assay.NonFiniteObjectiveError, match=r"iteration 0.*samples \(\d"):
        assay.optimize(problem, key=key, samples=64)


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        ({"method": "nelder-mead"}, "unknown method"),
        ({"gradient": "symbolic"}, "gradient must be"),
        ({"samples": 1}, "samples >= 2"),
        ({"samples": 0}, "positive integer"),
        ({"variance_weight": -0.1}, ">= 0"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"resample": True}, "resample is an option of Adam, not of 'L-BFGS-B'"),
    ],
)
def test_bad_arguments(key, arguments, message):
    with pytest.raises(ValueError, match=message):
        assay.optimize(linear_noise_problem(), key=key, **arguments)


def test_constraints_with_a_bounds_only_method_is_an_error(key):
    problem = linear_noise_problem(constraints=lambda theta: 1.0 - theta)
    with pytest.raises(ValueError, match="cannot honour"):
        assay.optimize(problem, key=key, method="L-BFGS-B")


def test_non_scalar_cost_is_an_error(key):
    problem = linear_noise_problem(cost=lambda t: jnp.stack([t["theta"], t["phi"]]))
    with pytest.raises(ValueError, match="scalar"):
        assay.optimize(problem, key=key)


def test_automatic_scale_is_a_power_of_two_typical_size():
    from assay.optimize.scipy import automatic_scale

    x0 = np.array([0.5, 0.1, -2.0, 0.0, 3.0])
    lower = np.array([-np.inf, -np.inf, -3.0, -1.0, -np.inf])
    upper = np.array([np.inf, np.inf, 0.0, 1.0, np.inf])
    scale = automatic_scale(x0, lower, upper)
    np.testing.assert_array_equal(scale, [0.5, 0.125, 2.0, 1.0, 4.0])
    np.testing.assert_array_equal((x0 / scale) * scale, x0)


@pytest.mark.parametrize("scale", ["auto", None])
def test_badly_scaled_problem_converges_either_way(key, scale):
    # Two parameters whose sizes differ by 1e3: the minimum is at (1e-3, 1).
    problem = assay.DesignProblem(
        jnp.array([2e-3, 3.0]),
        exogenous=STANDARD_NORMAL,
        simulate=lambda theta, phi: theta,
        cost=lambda x: (x[0] / 1e-3 - 1.0) ** 2 + (x[1] - 1.0) ** 2,
    )
    result = assay.optimize(problem, key=key, samples=4, variance_weight=0.0, scale=scale)
    np.testing.assert_allclose(result.design, [1e-3, 1.0], rtol=1e-5)
    assert result.settings["scale"] == scale


def test_unknown_scale_is_an_error(key):
    with pytest.raises(ValueError, match="scale"):
        assay.optimize(linear_noise_problem(), key=key, scale="unit")


def test_two_host_devices_reach_the_same_design(tmp_path):
    # The sample set is sharded over the devices; only the order of the final reductions
    # differs from one device, so the designs agree to round-off (float64).
    import subprocess
    import sys

    script = tmp_path / "run.py"
    script.write_text(
        "import os, sys\n"
        "os.environ['XLA_FLAGS'] = '--xla_force_host_platform_device_count=' + sys.argv[1]\n"
        "import jax\n"
        "jax.config.update('jax_enable_x64', True)\n"
        "import assay\n"
        "from assay.cases import load_problem\n"
        "r = assay.optimize(load_problem('toy'), key=jax.random.key(0), samples=64)\n"
        "print(len(jax.devices()), repr(float(r.design[0])), repr(r.objective))\n"
    )
    outputs = [
        subprocess.run(
            [sys.executable, str(script), devices], capture_output=True, text=True, check=True
        ).stdout.split()
        for devices in ("1", "2")
    ]
    assert [o[0] for o in outputs] == ["1", "2"]
    np.testing.assert_allclose(float(outputs[1][1]), float(outputs[0][1]), rtol=1e-10)
    np.testing.assert_allclose(float(outputs[1][2]), float(outputs[0][2]), rtol=1e-12)


def test_a_seed_as_key_gets_the_key_hint():
    with pytest.raises(ValueError, match=r"got the integer 0: pass jax\.random\.key\(0\)"):
        assay.optimize(linear_noise_problem(), key=0)


def test_non_finite_cost_shows_the_design_by_name_and_the_failing_draws(key):
    problem = assay.DesignProblem(
        {"gain": jnp.array(0.5), "kd": jnp.array(1.0)},
        exogenous=STANDARD_NORMAL,
        simulate=lambda theta, phi: theta["gain"] * theta["kd"] + phi["phi"],
        cost=lambda x: jnp.log(x),
    )
    phi = np.asarray(problem.sample_exogenous(key, 64)["phi"])
    failing = np.flatnonzero(phi < -0.5)
    assert failing.size > 3
    with pytest.raises(assay.NonFiniteObjectiveError) as error:
        assay.optimize(problem, key=key, samples=64)
    message = str(error.value)
    assert f"the cost is non-finite for {failing.size} samples" in message
    assert "design gain=0.5, kd=1." in message
    draws = "; ".join(f"sample {i}: phi={phi[i]:.6g}" for i in failing[:3])
    assert f"draws: {draws}." in message


def test_non_finite_gradient_names_the_entries_it_is_non_finite_in(key):
    # d/d gain of sqrt(gain) is infinite at gain = 0, for every sample; the cost is finite.
    problem = assay.DesignProblem(
        {"gain": jnp.array(0.0), "offset": jnp.array(1.0)},
        exogenous=STANDARD_NORMAL,
        simulate=lambda theta, phi: jnp.sqrt(theta["gain"]) + theta["offset"] * phi["phi"],
        cost=lambda x: x**2,
    )
    with pytest.raises(
        assay.NonFiniteObjectiveError,
        match=r"the gradient is non-finite for 8 samples, in gain \(0, 1, 2, 3, 4, 5, 6, 7\)",
    ):
        assay.optimize(problem, key=key, samples=8)
