import dataclasses

import jax
import jax.numpy as jnp
import matplotlib.figure
import numpy as np
import pytest

from assay.blocks import networks, rigid
from assay.cases import manipulation as m


def sample(problem, key, n):
    # numpyro broadcasts parameters by rank promotion, which tests/conftest.py forbids.
    with jax.numpy_rank_promotion("allow"):
        return problem.sample_exogenous(key, n)


def one(phis, i=0):
    return jax.tree.map(lambda x: x[i], phis)


@pytest.fixture(scope="module")
def corrected():
    return m.problem("corrected")


@pytest.fixture(scope="module")
def phis(corrected):
    return sample(corrected, jax.random.key(0), 8)


@pytest.fixture(scope="module")
def batch():
    """jit(vmap(simulate)) per variant, compiled once per variant for the module."""
    cache = {}

    def run(design, phis, variant="corrected"):
        if variant not in cache:
            cache[variant] = jax.jit(
                jax.vmap(lambda d, p: m.simulate(d, p, variant), in_axes=(None, 0))
            )
        return cache[variant](design, phis)

    return run


@pytest.fixture(scope="module")
def traces(corrected, phis, batch):
    """Traces of the 8 draws for the corrected variant and for each paper flag on its own."""
    variants = {
        "corrected": "corrected",
        "late_bias": m.Variant(bias_after_activation=True),
        "short": m.Variant(drop_final_step=True),
    }
    return {name: batch(corrected.design, phis, v) for name, v in variants.items()}


def test_problem_layout(corrected):
    assert corrected.size == 454
    assert networks.count_parameters(corrected.design["planner"]) == 452
    np.testing.assert_array_equal(corrected.design["gains"], [10.0, 10.0])
    lower, upper = corrected.flat_bounds()
    assert np.all(np.isneginf(lower))
    # ravel_pytree orders dict keys: "gains" first.
    np.testing.assert_array_equal(upper[:2], [10.0, 10.0])
    assert np.all(np.isposinf(upper[2:]))
    assert sorted(corrected.exogenous) == sorted(
        [
            *m.FRICTION_NAMES,
            "box_mass",
            "desired_pose",
            "robot1_displacement",
            "robot2_displacement",
        ]
    )
    assert sorted(corrected.metric_functions) == ["cost", "heading_error", "position_error"]


def test_exogenous_ranges(corrected):
    draws = sample(corrected, jax.random.key(1), 2000)
    for name, (low, high) in m.UNIFORM_RANGES.items():
        values = np.asarray(draws[name])
        assert np.all(values >= np.asarray(low)) and np.all(values <= np.asarray(high))
    assert draws["desired_pose"].shape == (2000, 3)
    # Independent draws in the corrected variant: friction coefficients uncorrelated.
    r = np.corrcoef(draws["friction_robot_ground"], draws["friction_box_ground"])[0, 1]
    assert abs(r) < 4 / np.sqrt(2000)
    std = np.asarray(draws["robot1_displacement"]).std(axis=0)
    np.testing.assert_allclose(std, 0.1, rtol=0.1)


def test_sensitivity_nominal_freezes_everything_else(corrected):
    assert m.CASE.certify_metric in corrected.metric_functions
    frozen = corrected.freeze(**m.CASE.sensitivity.nominal)
    assert frozen.varying == sorted(m.CASE.sensitivity.vary)


def test_bad_variant():
    with pytest.raises(ValueError, match=r"corrected.*paper"):
        m.problem("papre")


def test_network_key_draws_another_initial_planner(corrected):
    other = m.problem("corrected", network_key=18)
    np.testing.assert_array_equal(other.design["gains"], corrected.design["gains"])
    first = jax.tree.leaves(corrected.design["planner"])
    second = jax.tree.leaves(other.design["planner"])
    assert not any(np.array_equal(a, b) for a, b in zip(first, second, strict=True))
    # 0.1·N(0, 1) weights: the sample std of 452 draws is within 0.1 · (1 ± 4/sqrt(2·452)).
    weights = np.concatenate([np.ravel(leaf) for leaf in second])
    assert abs(weights.std() - 0.1) < 0.1 * 4 / np.sqrt(2 * weights.size)
    assert other.name == "manipulation-corrected-network18"
    assert corrected.name == "manipulation-corrected"


@pytest.mark.parametrize("key", [-1, 1.5, True, "18"])
def test_bad_network_key(key):
    with pytest.raises(ValueError, match="network_key"):
        m.problem(network_key=key)


def test_bad_design(corrected, phis):
    with pytest.raises(ValueError, match="gains"):
        m.simulate({"gains": jnp.zeros(3), "planner": corrected.design["planner"]}, one(phis))
    with pytest.raises(ValueError, match="keys"):
        m.simulate(jnp.zeros(454), one(phis))


def test_trace_shapes(traces):
    traces = traces["corrected"]
    assert traces.box.shape == (8, m.PUSH_STEPS + 1, 3)
    assert traces.robots.shape == (8, m.PUSH_STEPS + 1, 2, 3)
    assert traces.paths.shape == (8, 2, 3, 2)
    assert traces.box.dtype == jnp.float64
    # Pushing starts from the settled box, at the origin of its own frame.
    np.testing.assert_allclose(traces.box[:, 0], 0.0, atol=1e-12)
    # The planned paths start at the robots and end beside the box at the target.
    np.testing.assert_allclose(traces.paths[:, :, 0], traces.robots[:, 0, :, :2], atol=1e-12)
    for i in range(8):
        for r in range(2):
            end = rigid.from_frame(traces.target[i], jnp.asarray(m.ROBOT_OFFSETS[r]))[:2]
            np.testing.assert_allclose(traces.paths[i, r, -1], end, atol=1e-12)


def test_nominal_start_does_not_move_the_box(corrected, batch):
    # Robots exactly touching the box and at rest: no contact force, nothing moves in settling.
    phis = sample(corrected.freeze(**m.CASE.sensitivity.nominal), jax.random.key(2), 1)
    trace = one(batch(corrected.design, phis))
    np.testing.assert_allclose(trace.settled, 0.0, atol=1e-12)
    np.testing.assert_allclose(trace.target, [0.3, 0.3, 0.3], atol=1e-12)
    # And the push brings the box closer to the target than it started.
    assert float(m.cost(trace)) < 0.5 * 0.27


def test_pushing_reduces_the_error(traces):
    traces = traces["corrected"]
    costs = jax.vmap(m.cost)(traces)
    start = jnp.sum(traces.target**2, axis=-1)
    assert float(costs.mean()) < 0.5 * float(start.mean())
    position = jax.vmap(m.position_error)(traces)
    heading = jax.vmap(m.heading_error)(traces)
    np.testing.assert_allclose(position**2 + heading**2, costs, rtol=1e-12)


def test_paper_variant_draws_every_uniform_at_one_quantile(corrected):
    key = jax.random.key(3)
    paper = sample(m.problem("paper"), key, 50)
    independent = sample(corrected, key, 50)
    quantile = (np.asarray(paper["friction_robot_ground"]) - 0.6) / 0.2
    for name, (low, high) in m.UNIFORM_RANGES.items():
        low, high = np.asarray(low), np.asarray(high)
        expected = low + (high - low) * quantile.reshape((50,) + (1,) * low.ndim)
        np.testing.assert_allclose(paper[name], expected, rtol=1e-12)
    # The shared variate is the corrected draw of friction_robot_ground; the normals are as there.
    for name in ("friction_robot_ground", "robot1_displacement", "robot2_displacement"):
        np.testing.assert_array_equal(paper[name], independent[name])


def test_paper_variant_keeps_frozen_names_frozen():
    # The sensitivity study freezes mass and target: the shared quantile must not move them,
    # and the varied frictions stay correlated, so slopes divide by what was simulated.
    frozen = m.problem("paper").freeze(**m.CASE.sensitivity.nominal)
    draws = sample(frozen, jax.random.key(4), 20)
    np.testing.assert_array_equal(draws["box_mass"], 1.0)
    np.testing.assert_array_equal(draws["desired_pose"], np.full((20, 3), 0.3))
    np.testing.assert_array_equal(draws["robot1_displacement"], 0.0)
    quantile = (np.asarray(draws["friction_robot_ground"]) - 0.6) / 0.2
    np.testing.assert_allclose(draws["friction_box_ground"], 0.4 + 0.2 * quantile, rtol=1e-12)
    np.testing.assert_allclose(draws["friction_box_robot"], 0.1 + 0.2 * quantile, rtol=1e-12)


def test_bias_flag_changes_only_the_plan_middle(corrected, traces):
    late, plain = traces["late_bias"], traces["corrected"]
    params = corrected.design["planner"]
    w0, b0, w1, b1 = (
        params[k] for k in ["layer0_weight", "layer0_bias", "layer1_weight", "layer1_bias"]
    )
    for i in range(3):
        for trace, hidden in [
            (plain, lambda x: jnp.tanh(w0 @ x + b0)),
            (late, lambda x: jnp.tanh(w0 @ x) + b0),
        ]:
            features = jnp.concatenate([trace.robots[i, 0].reshape(-1), trace.target[i]])
            start, end = trace.paths[i, :, 0], trace.paths[i, :, 2]
            offset = trace.paths[i, :, 1] - 0.5 * (start + end)
            np.testing.assert_allclose(offset.reshape(-1), w1 @ hidden(features) + b1, atol=1e-12)
    # Same start (settling does not depend on the planner) and same ends.
    np.testing.assert_allclose(late.paths[:, :, 0], plain.paths[:, :, 0], atol=1e-12)
    np.testing.assert_allclose(late.paths[:, :, 2], plain.paths[:, :, 2], atol=1e-12)
    assert np.abs(late.paths[:, :, 1] - plain.paths[:, :, 1]).max() > 1e-3


def test_drop_final_step_flag(traces):
    short, full = traces["short"], traces["corrected"]
    assert short.box.shape[1] == full.box.shape[1] - 1
    np.testing.assert_allclose(short.box, full.box[:, :-1], atol=1e-12)
    assert not np.allclose(jax.vmap(m.cost)(short), jax.vmap(m.cost)(full))


def test_paper_variant_is_all_three_flags():
    assert m.VARIANTS["paper"] == m.Variant(True, True, True)
    assert dataclasses.asdict(m.VARIANTS["corrected"]) == {
        "correlated_uniforms": False,
        "bias_after_activation": False,
        "drop_final_step": False,
    }


def test_step_jitted_matches_eager():
    physics = m.Physics(*(jnp.asarray(x) for x in (0.7, 0.5, 0.2, 1.05)))
    # Robots overlapping the box, driving: contact, friction and tracking all active.
    state = m.initial_state(jnp.array([[0.03, 0.02, 0.1], [-0.02, 0.04, -0.2]]))
    commands = jnp.array([[0.3, 0.5], [0.2, -0.4]])
    jitted = jax.jit(m.step)
    eager, fast = state, state
    for _ in range(5):
        eager = m.step(eager, commands, physics)
        fast = jitted(fast, commands, physics)
    np.testing.assert_allclose(fast.box.pose, eager.box.pose, rtol=1e-10, atol=1e-13)
    for fast_robot, eager_robot in zip(fast.robots, eager.robots, strict=True):
        np.testing.assert_allclose(
            fast_robot.velocity, eager_robot.velocity, rtol=1e-10, atol=1e-13
        )
    assert float(jnp.abs(eager.box.velocity).max()) > 1e-3  # the robots did push the box


@pytest.mark.slow
def test_simulate_jitted_matches_eager(corrected, phis):
    phi = one(phis, 3)
    eager = m.simulate(corrected.design, phi)
    jitted = jax.jit(m.simulate)(corrected.design, phi)
    np.testing.assert_allclose(jitted.box, eager.box, rtol=1e-9, atol=1e-12)


def test_step_in_both_forms():
    """The scans carry tuples of entries; a step gives the numbers it gives on arrays."""
    physics = m.Physics(*(jnp.asarray(x) for x in (0.7, 0.5, 0.2, 1.05)))
    state = m.initial_state(jnp.array([[0.03, 0.02, 0.1], [-0.02, 0.04, -0.2]]))
    commands = jnp.array([[0.3, 0.5], [0.2, -0.4]])
    pairs = ((commands[0, 0], commands[0, 1]), (commands[1, 0], commands[1, 1]))
    arrays, entries = state, state.as_entries()
    for _ in range(3):
        arrays, entries = m.step(arrays, commands, physics), m.step(entries, pairs, physics)
    for got, want in zip([entries.box, *entries.robots], [arrays.box, *arrays.robots], strict=True):
        assert isinstance(got.pose, tuple)
        np.testing.assert_allclose(jnp.stack(got.pose), want.pose, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(jnp.stack(got.velocity), want.velocity, rtol=1e-14, atol=1e-15)
    with pytest.raises(ValueError, match=r"commands must have shape \(2, 2\)"):
        m.step(state, jnp.zeros(2), physics)


def test_step_gradients_finite_through_contact():
    state = m.initial_state(jnp.array([[0.03, 0.02, 0.1], [-0.02, 0.04, -0.2]]))

    def final_box(commands, masses):
        physics = m.Physics(jnp.asarray(0.7), jnp.asarray(0.5), jnp.asarray(0.2), masses)
        s = state
        for _ in range(3):
            s = m.step(s, commands, physics)
        return jnp.sum(s.box.pose)

    grads = jax.jit(jax.grad(final_box, argnums=(0, 1)))(jnp.array([[0.3, 0.5], [0.2, -0.4]]), 1.0)
    assert all(np.all(np.isfinite(g)) for g in grads)
    assert float(jnp.abs(grads[0]).max()) > 0 and float(grads[1]) != 0.0


@pytest.mark.slow
def test_gradients_finite(corrected, phis):
    small = jax.tree.map(lambda x: x[:4], phis)
    value, grad = jax.jit(jax.value_and_grad(lambda d: corrected.objective(d, small, 0.1)))(
        corrected.design
    )
    leaves = jax.tree_util.tree_leaves(grad)
    assert np.isfinite(float(value))
    assert all(np.all(np.isfinite(leaf)) for leaf in leaves)
    assert all(float(jnp.abs(leaf).max()) > 0 for leaf in leaves)


@pytest.mark.slow
def test_gradient_matches_finite_differences(corrected, phis):
    small = jax.tree.map(lambda x: x[:4], phis)
    flat = corrected.flatten(corrected.design)

    def objective(x):
        return corrected.objective(corrected.unflatten(x), small, 0.1)

    value_and_grad = jax.jit(jax.value_and_grad(objective))
    _, grad = value_and_grad(flat)
    direction = jax.random.normal(jax.random.key(3), flat.shape, flat.dtype)
    direction = direction.at[:2].set(0.0)  # the gains sit at their bound
    h = 1e-5
    fd = (value_and_grad(flat + h * direction)[0] - value_and_grad(flat - h * direction)[0]) / (
        2 * h
    )
    # The objective has kinks (contact onset, friction saturation, clipped normal force) that
    # a ±h step can straddle; observed agreement is 1.5e-4, so allow 1e-3.
    assert float(grad @ direction) == pytest.approx(float(fd), rel=1e-3)


@pytest.mark.slow
def test_figures(corrected):
    figs = m.figures(
        corrected, {"initial": corrected.design, "optimized": corrected.design}, jax.random.key(0)
    )
    assert sorted(figs) == ["pushes-grid.png", "pushes.png"]
    assert all(isinstance(f, matplotlib.figure.Figure) for f in figs.values())
    assert len(figs["pushes.png"].axes) == 2
    assert len(figs["pushes-grid.png"].axes) == 9
    with pytest.raises(ValueError, match="designs"):
        m.figures(corrected, {}, jax.random.key(0))
