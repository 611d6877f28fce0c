import dataclasses

import jax
import jax.numpy as jnp
import matplotlib
import numpy as np
import pytest

from assay.blocks import ekf
from assay.cases import agv
from assay.certify.sampling import block_maxima

matplotlib.use("Agg")


@pytest.fixture(scope="module")
def paper():
    return agv.problem("paper")


@pytest.fixture(scope="module")
def phis512(paper):
    return sample(paper, jax.random.key(0), 512)


def sample(problem, key, n):
    # numpyro's samplers broadcast parameters against the sample shape, which
    # jax_numpy_rank_promotion="raise" (tests/conftest.py) rejects.
    with jax.numpy_rank_promotion("allow"):
        return problem.sample_exogenous(key, n)


def one(phis, i=0):
    return jax.tree.map(lambda x: x[i], phis)


def test_problem_layout(paper):
    assert paper.size == 6
    np.testing.assert_array_equal(paper.design, agv.INITIAL_DESIGN)
    lower, upper = paper.flat_bounds()
    np.testing.assert_array_equal(lower, [-np.inf, -np.inf, -3, -1, -3, -1])
    np.testing.assert_array_equal(upper, [np.inf, np.inf, 0, 1, 0, 1])
    phis = sample(paper, jax.random.key(1), 4)
    assert phis["initial_state"].shape == (4, 3)
    assert phis["actuation_noise"].shape == (4, agv.STEPS, 3)
    assert phis["measurement_noise"].shape == (4, agv.STEPS, 3)
    assert agv.OBSTACLES.shape == (12, 2)


def test_noise_scales_follow_q_and_r(paper):
    phis = sample(paper, jax.random.key(2), 2000)
    # 120,000 draws per component: the sample std is within 1% of the truth at ~3.5 sigma.
    np.testing.assert_allclose(
        np.std(phis["actuation_noise"], axis=(0, 1)),
        np.sqrt(np.diag(agv.PROCESS_COVARIANCE)),
        rtol=0.01,
    )
    np.testing.assert_allclose(
        np.std(phis["measurement_noise"], axis=(0, 1)), np.sqrt([0.1, 0.01, 0.01]), rtol=0.01
    )


def test_trace_shapes_and_metrics(paper, phis512):
    trace = agv.simulate(paper.design, one(phis512), "corrected")
    T = agv.STEPS
    assert trace.states.shape == (T + 1, 3)
    assert trace.estimates.shape == (T + 1, 3)
    assert trace.covariances.shape == (T + 1, 3, 3)
    assert trace.values.shape == (T + 1,)
    assert trace.controls.shape == (T, 2)
    np.testing.assert_array_equal(trace.states[0], one(phis512)["initial_state"])
    error = np.linalg.norm(np.asarray(trace.states - trace.estimates)[:, :2], axis=1)
    np.testing.assert_allclose(agv.max_estimation_error(trace), error.max(), rtol=1e-12)
    eigenvalues = np.linalg.eigvalsh(np.asarray(trace.covariances))
    assert eigenvalues.min() > 0


@pytest.mark.parametrize("variant", ["paper", "corrected"])
def test_jit_scan_matches_eager_steps(paper, phis512, variant):
    phi = one(phis512, 3)
    trace = jax.jit(lambda d, p: agv.simulate(d, p, variant))(paper.design, phi)
    carry = agv.initial_carry(phi["initial_state"])
    for t in range(agv.STEPS):
        noise = (phi["actuation_noise"][t], phi["measurement_noise"][t])
        carry, (state, estimate, cov, value, control) = agv.step(
            paper.design, carry, noise, variant
        )
        np.testing.assert_allclose(trace.controls[t], control, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(trace.states[t + 1], state, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(trace.estimates[t + 1], estimate, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(trace.covariances[t + 1], cov, rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(trace.values[t + 1], value, rtol=1e-9)


def test_corrected_jacobian_is_the_exact_derivative():
    theta = jnp.asarray(agv.PAPER_OPTIMUM)
    for mean in [jnp.array([-2.2, 0.5, 0.1]), jnp.array([-0.4, -0.2, 2.0])]:
        exact = jax.jacfwd(lambda q: agv.measurement(theta, q))(mean)
        np.testing.assert_allclose(agv.measurement_jacobian(theta, mean), exact, rtol=1e-14)
        scaled = agv.measurement_jacobian(theta, mean, "paper")
        ranges = agv.measurement(theta, mean)[1:]
        np.testing.assert_allclose(scaled[1:], ranges[:, None] * exact[1:], rtol=1e-14)
        np.testing.assert_allclose(scaled[0], exact[0])


@pytest.mark.parametrize("flag", ["scaled_range_jacobian", "measure_before_step"])
def test_each_defect_changes_the_result(paper, phis512, flag):
    corrected = agv.VARIANTS["corrected"]
    defect = dataclasses.replace(corrected, **{flag: True})
    phis = jax.tree.map(lambda x: x[:32], phis512)
    costs = jax.jit(jax.vmap(lambda p, v=corrected: agv.cost(agv.simulate(paper.design, p, v))))
    with_defect = jax.jit(jax.vmap(lambda p: agv.cost(agv.simulate(paper.design, p, defect))))
    difference = np.abs(np.asarray(costs(phis) - with_defect(phis)))
    assert difference.min() > 1e-6


def test_measure_before_step_uses_the_pre_step_state(paper, phis512):
    phi = one(phis512)
    carry = agv.initial_carry(phi["initial_state"])
    noise = (phi["actuation_noise"][0], phi["measurement_noise"][0])
    variant = dataclasses.replace(agv.VARIANTS["corrected"], measure_before_step=True)
    new, _ = agv.step(paper.design, carry, noise, variant)
    # The true motion is the same; only the measurement (hence the estimate) differs.
    post, _ = agv.step(paper.design, carry, noise, "corrected")
    np.testing.assert_allclose(new.state, post.state)
    z_old = agv.measurement(paper.design, carry.state) + noise[1]
    z_new = agv.measurement(paper.design, post.state) + noise[1]
    assert not np.allclose(z_old, z_new)
    assert not np.allclose(new.belief.mean, post.belief.mean)


def test_angle_wrapping_only_in_the_corrected_variant(paper):
    # The same physical heading, but the estimate is carried 2π away from the truth.
    state = jnp.array([-2.2, 0.5, 0.2])
    belief = ekf.init(jnp.array([-2.2, 0.5, 0.2 + 2 * np.pi]), agv.INITIAL_COVARIANCE)
    carry = type(agv.initial_carry(state))(state=state, belief=belief)
    noise = (jnp.zeros(3), jnp.zeros(3))
    unwrapped = dataclasses.replace(agv.VARIANTS["corrected"], wrap_angles=False)
    wrapped_next, _ = agv.step(paper.design, carry, noise, "corrected")
    unwrapped_next, _ = agv.step(paper.design, carry, noise, unwrapped)
    # Noise-free, the prediction turns the estimate exactly as the true heading turned.
    predicted = 2 * np.pi + float(wrapped_next.state[2])
    # Wrapped: the compass agrees with the estimate modulo 2π, so the heading stays put.
    assert abs(float(wrapped_next.belief.mean[2]) - predicted) < 1e-6
    # Unwrapped: a -2π residual pulls the estimate by about -2π·K, K = P/(P+R) = 0.0035/0.1035.
    shift = float(unwrapped_next.belief.mean[2]) - predicted
    np.testing.assert_allclose(shift, -2 * np.pi * 0.0035 / 0.1035, rtol=0.1)


def test_paper_initial_cost_reproduces_the_logged_value(paper, phis512):
    costs = np.asarray(jax.jit(lambda d: paper.evaluate(d, phis512))(paper.design))
    standard_error = costs.std(ddof=1) / np.sqrt(costs.size)  # about 0.04 here
    # The logged 3.94 is itself one 512-sample mean: the difference of two independent means
    # has standard error sqrt(2)·SE; allow 3 of those (a fixed key makes the test deterministic).
    assert abs(costs.mean() - 3.94) < 3 * np.sqrt(2) * standard_error


def test_authors_optimum_beats_initial_design(paper, phis512):
    evaluate = jax.jit(lambda d: paper.evaluate(d, phis512))
    initial = np.asarray(evaluate(paper.design))
    optimum = np.asarray(evaluate(jnp.asarray(agv.PAPER_OPTIMUM)))
    difference = initial - optimum  # paired: same exogenous draws
    standard_error = difference.std(ddof=1) / np.sqrt(difference.size)
    assert difference.mean() > 5 * standard_error
    # The logged optimum: mean 3.145, variance 0.116.
    assert abs(optimum.mean() - 3.145) < 4 * optimum.std(ddof=1) / np.sqrt(optimum.size)


@pytest.mark.parametrize("variant", ["paper", "corrected"])
def test_objective_gradient_is_finite(variant):
    problem = agv.problem(variant)
    phis = sample(problem, jax.random.key(3), 64)
    value, grad = jax.jit(jax.value_and_grad(lambda d: problem.objective(d, phis, 0.1)))(
        problem.design
    )
    assert np.isfinite(value) and grad.shape == (6,) and np.all(np.isfinite(grad))
    assert np.any(grad != 0)


def test_float32_simulation(paper, phis512):
    phi = jax.tree.map(lambda x: x.astype(jnp.float32), one(phis512))
    trace = agv.simulate(paper.design.astype(jnp.float32), phi, "corrected")
    assert trace.states.dtype == jnp.float32
    trace64 = agv.simulate(paper.design, one(phis512), "corrected")
    np.testing.assert_allclose(agv.cost(trace), agv.cost(trace64), rtol=1e-3)


def test_bad_arguments_raise(paper, phis512):
    with pytest.raises(ValueError, match=r"unknown AGV variant 'papr'.*corrected.*paper"):
        agv.problem("papr")
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        agv.simulate(jnp.zeros(5), one(phis512))
    bad = dict(one(phis512), actuation_noise=jnp.zeros((10, 3)))
    with pytest.raises(ValueError, match=r"\(60, 3\)"):
        agv.simulate(paper.design, bad)


def test_trajectories_and_plot(paper, phis512):
    import matplotlib.pyplot as plt

    phis = jax.tree.map(lambda x: x[:3], phis512)
    true, estimated = agv.trajectories(paper.design, phis, variant="paper")
    assert true.shape == estimated.shape == (3, agv.STEPS + 1, 2)
    np.testing.assert_allclose(estimated[:, 0], np.broadcast_to(agv.INITIAL_MEAN[:2], (3, 2)))
    figure = plt.figure()
    ax = agv.plot_trajectories(figure.gca(), paper.design, true, estimated, resolution=30)
    assert len(ax.lines) == 6 and len(ax.patches) == 12
    plt.close(figure)


def test_single_precision_certification_runs_agree_with_double():
    # Float32 simulation of the same draws: on 300 blocks of 1,000 the maxima differed by at
    # most 2.4e-5 relative (docs/design.md); 1e-3 leaves a factor of 40 for other draws.
    problem = agv.problem()
    runs = dict(key=jax.random.key(8), metric="max_estimation_error", blocks=2, block_size=200)
    double = block_maxima(problem, problem.design, **runs)
    single = block_maxima(problem, problem.design, precision="single", **runs)
    np.testing.assert_allclose(single.maxima, double.maxima, rtol=1e-3)
    assert not np.array_equal(single.maxima, double.maxima)
