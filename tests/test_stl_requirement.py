"""STL requirements in a design problem: metric, constraint, case, command line and run."""

import json
import re
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

import assay
from assay import stl
from assay.cases import Case, agv, load_case, load_problem
from assay.cli import main
from assay.fingerprint import problem_fingerprint
from assay.pipeline import RunConfig, SettingError, run

STEPS = 20
DT = 0.5


def _walker(theta, phi):
    """A position that advances by theta[0] a step, with noise: the signal "x" over 21 samples."""
    steps = theta[0] * DT + phi["noise"]
    return jnp.concatenate([jnp.zeros(1), jnp.cumsum(steps)])


def _walker_problem() -> assay.DesignProblem:
    return assay.DesignProblem(
        jnp.array([1.0]),
        exogenous={"noise": dist.Normal(jnp.zeros(STEPS), 0.05).to_event(1)},
        simulate=_walker,
        cost=lambda trace: jnp.mean(trace**2),
    )


def _x(trace):
    return {"x": trace}


def test_a_requirement_is_the_robustness_of_its_formula_on_the_trace():
    requirement = stl.Requirement("F[0,10](x > 2)", signals=_x, dt=DT)
    trace = jnp.linspace(0.0, 4.0, STEPS + 1)
    expected = float(stl.robustness(stl.parse("F[0,10](x > 2)"), {"x": trace}, DT))
    assert float(requirement.robustness(trace)) == pytest.approx(expected)
    assert float(requirement.robustness(trace)) == pytest.approx(2.0)  # x reaches 4 at 10 s
    assert float(requirement.violation(trace)) == pytest.approx(-2.0)
    assert requirement.text == str(stl.parse("F[0,10](x > 2)"))


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (dict(formula="x > 2", dt=DT), "no temporal operator"),
        (dict(formula="G(x >", dt=DT), "column"),
        (dict(formula=3.0, dt=DT), "STL text"),
        (dict(formula="G(x > 2)", dt=0.0), "dt must be a positive number"),
        (dict(formula="G(x > 2)", dt=True), "dt must be a positive number"),
        (dict(formula="G(x > 2)", dt=DT, smooth=-1.0), "positive temperature"),
    ],
)
def test_a_bad_requirement_is_refused_saying_what_to_write(arguments, message):
    with pytest.raises(ValueError, match=message):
        stl.Requirement(signals=_x, **arguments)


def test_a_requirement_as_a_metric_is_checked_on_the_trace_when_it_is_added():
    problem = _walker_problem()
    good = stl.Requirement("G[0,10](x > -1)", signals=_x, dt=DT)
    added = problem.with_metrics(requirement=good.violation)
    assert sorted(added.metric_functions) == ["cost", "requirement"]
    phis = problem.sample_exogenous(jax.random.key(0), 8)
    values = added.evaluate(added.design, phis, "requirement")
    traces = jax.vmap(_walker, in_axes=(None, 0))(added.design, phis)
    np.testing.assert_allclose(values, -jax.vmap(good.robustness)(traces))
    unknown = stl.Requirement("G(speed > 0)", signals=_x, dt=DT)
    with pytest.raises(ValueError, match=r"metric 'requirement'.*speed.*x"):
        problem.with_metrics(requirement=unknown.violation)
    too_long = stl.Requirement("G[0,20](x > 0)", signals=_x, dt=DT)  # 41 samples, 21 given
    with pytest.raises(ValueError, match="metric 'requirement'"):
        problem.with_metrics(requirement=too_long.violation)
    with pytest.raises(ValueError, match="cannot be called 'cost'"):
        problem.with_metrics(cost=good.violation)
    with pytest.raises(ValueError, match="must return a scalar"):
        problem.with_metrics(trace=lambda trace: trace)


def test_the_fingerprint_of_a_problem_records_its_requirement():
    problem = _walker_problem()

    def with_text(text):
        requirement = stl.Requirement(text, signals=_x, dt=DT)
        return problem_fingerprint(problem.with_metrics(requirement=requirement.violation))

    assert with_text("G[0,5](x > 0.1)") == with_text("G[0,5](x > 0.1)")
    assert with_text("G[0,5](x > 0.1)") != with_text("G[0,5](x > 0.2)")
    # deep in the formula, beyond the depth at which captured values are summarized
    deep = "G[0,1](F[0,1](G[0,1](F[0,1](G[0,1](F[0,1](x > {})))))) & F[0,2](x > 0)"
    assert with_text(deep.format(0.1)) != with_text(deep.format(0.2))


def test_a_requirement_constraint_holds_on_every_run_of_its_sample_set():
    """SLSQP on a problem that wants to stand still, constrained to pass x = 2 within 10 s."""
    problem = _walker_problem()
    requirement = stl.Requirement("F[0,10](x > 2)", signals=_x, dt=DT, smooth=0.01)
    constrained = requirement.constrain(problem, key=jax.random.key(1), runs=16, margin=0.05)
    margins = constrained.constraints(constrained.design)
    assert margins.shape == (16,)
    result = assay.optimize(
        constrained, key=jax.random.key(2), samples=16, variance_weight=0.0, method="SLSQP"
    )
    final = np.asarray(constrained.constraints(result.design))
    # feasible on all 16 runs (to SLSQP's tolerance), and the least margin is active: the
    # cost pulls the speed down until some run just reaches 2.05 within 10 s
    assert final.min() == pytest.approx(0.0, abs=1e-4)
    # without noise the speed that reaches 2.05 at 10 s is 0.205; the noise's 20-step sum has
    # standard deviation 0.05 * sqrt(20) = 0.22 m, so the worst of 16 runs moves it by at most
    # about 2.5 * 0.22 / 10 = 0.06
    assert float(result.design[0]) == pytest.approx(0.205, abs=0.06)


def test_the_agv_case_certifies_its_requirement_and_takes_another():
    problem = agv.problem()
    assert "requirement" in problem.metric_functions
    phis = problem.sample_exogenous(jax.random.key(0), 4)
    values = problem.evaluate(jnp.asarray(agv.PAPER_OPTIMUM), phis, "requirement")
    # the paper's optimum keeps clear of the obstacles and reaches the goal region
    assert np.all(np.asarray(values) < 0)
    other = agv.CASE.requirement("G(estimation_error < 1)", problem)
    assert np.all(np.asarray(other.evaluate(problem.design, phis, "requirement")) < 0)
    with pytest.raises(ValueError, match=r"clearance.*estimation_error.*goal_distance"):
        agv.CASE.requirement("G(speed > 0)", problem)
    with pytest.raises(ValueError, match="signals"):
        load_case("toy").requirement("G(x > 0)", load_problem("toy"))


def test_a_case_gives_signals_and_dt_together():
    with pytest.raises(ValueError, match="signals and dt go together"):
        Case(_walker_problem, signals=_x)


def test_a_run_config_with_a_spec_certifies_the_requirement():
    config = RunConfig(case="agv", spec="G(clearance > 0.01)")
    assert config.certified_metric() == "requirement"
    assert config.problem_spec() is None
    assert RunConfig(case="agv", spec="G(clearance > 0.01)", metric="cost").certified_metric() == (
        "cost"
    )
    assert RunConfig(case="agv").problem_spec() == ("agv", {})
    with pytest.raises(SettingError, match=r"spec must be.*speed"):
        RunConfig(case="agv", spec="G(speed > 0)").validate()


_PROBLEM_FILE = textwrap.dedent(
    """
    import jax.numpy as jnp
    import numpyro.distributions as dist

    import assay
    from assay.cases import Case

    def problem():
        def simulate(theta, phi):
            steps = theta[0] * 0.5 + phi["noise"]
            return jnp.concatenate([jnp.zeros(1), jnp.cumsum(steps)])

        return assay.DesignProblem(
            jnp.array([1.0]),
            exogenous={"noise": dist.Normal(jnp.zeros(20), 0.05).to_event(1)},
            simulate=simulate,
            cost=lambda trace: jnp.mean((trace - 3.0) ** 2),
            name="walker",
        )

    CASE = Case(problem, signals=lambda trace: {"x": trace}, dt=0.5)
    """
)


@pytest.fixture(scope="module")
def walker_case(tmp_path_factory):
    folder = tmp_path_factory.mktemp("walker")
    (folder / "walker.py").write_text(_PROBLEM_FILE)
    return f"{folder / 'walker.py'}:problem"


def test_a_run_with_a_spec_certifies_it_and_draws_its_robustness(walker_case, tmp_path):
    config = RunConfig(
        case=walker_case,
        spec="F[0,10](x > 2)",
        samples=16,
        max_iterations=5,
        blocks=10,
        block_size=20,
        holdout=0,
    )
    run(config, tmp_path)
    certificate = assay.Certificate.load(tmp_path / "certificate-optimized.json")
    assert certificate.metric == "requirement"
    assert (tmp_path / "figures" / "requirement.png").is_file()
    assert RunConfig.from_toml(tmp_path / "config.toml").spec == "F[0,10](x > 2)"


def test_the_command_line_certifies_a_spec_in_its_own_folder(walker_case, tmp_path, capsys):
    common = [
        "certify",
        walker_case,
        "--blocks",
        "10",
        "--block-size",
        "10",
        "--holdout",
        "0",
        "--quiet",
    ]
    first, second = tmp_path / "a", tmp_path / "b"
    assert main([*common, "--spec", "F[0,10](x > 2)", "--out", str(first)]) == 0
    assert main([*common, "--spec", "G(x > -1)", "--out", str(second)]) == 0
    certificates = [
        json.loads((f / "certificate-worst-case.json").read_text()) for f in (first, second)
    ]
    assert [c["metric"] for c in certificates] == ["requirement", "requirement"]
    assert certificates[0]["maxima"] != certificates[1]["maxima"]
    capsys.readouterr()
    assert main([*common, "--spec", "G(speed > 0)"]) == 2
    assert "--spec" in capsys.readouterr().err


def test_the_stl_page_runs_as_printed(capsys):
    """Every Python block of docs/stl.md runs; each one followed by an output block prints it."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "stl.md").read_text()
    pieces = text.split("```python\n")[1:]
    assert len(pieces) >= 2
    for index, piece in enumerate(pieces):
        code, after = piece.split("```", 1)
        exec(compile(code, f"docs/stl.md block {index}", "exec"), {"__name__": "stl_page"})
        printed = capsys.readouterr().out
        shown = re.match(r"\s*```\n(.*?)^```", after, re.S | re.M)
        if shown is not None:
            assert printed == shown.group(1), f"docs/stl.md block {index} printed {printed!r}"
