"""`assay.cases`: loading a case, its optional hooks and the rule for the certified metric."""

import pytest

from assay.cases import CaseHooks, case_hooks, certified_metric, load_problem

METRIC_PROBLEM = """
import jax.numpy as jnp
import numpyro.distributions as dist
import assay

{hooks}

def make():
    return assay.DesignProblem(
        jnp.array([0.0]),
        exogenous={{"target": dist.Normal(1.0, 0.1)}},
        simulate=lambda theta, phi: theta[0] - phi["target"],
        cost=lambda error: error**2,
        metrics={{"miss": lambda error: jnp.abs(error)}},
    )
"""


def problem_file(tmp_path, hooks=""):
    path = tmp_path / "metric_problem.py"
    path.write_text(METRIC_PROBLEM.format(hooks=hooks))
    return f"{path}:make"


def test_a_module_without_hooks_gets_none_and_certifies_the_cost(tmp_path):
    spec = problem_file(tmp_path)
    assert case_hooks(spec) == CaseHooks()
    assert certified_metric(spec, problem=load_problem(spec)) == "cost"


def test_the_given_metric_wins_over_the_case_s_and_both_are_checked(tmp_path):
    spec = problem_file(tmp_path, 'CERTIFY_METRIC = "miss"')
    problem = load_problem(spec)
    assert certified_metric(spec) == "miss"
    assert certified_metric(spec, "cost", problem) == "cost"
    with pytest.raises(ValueError, match=r"metric must be a metric of problem: \['cost', 'miss'\]"):
        certified_metric(spec, "speed", problem)


def test_a_case_metric_the_problem_lacks_is_named_as_the_case_s(tmp_path):
    spec = problem_file(tmp_path, 'CERTIFY_METRIC = "speed"')
    assert certified_metric(spec) == "speed"  # unchecked without the problem
    with pytest.raises(ValueError, match=r"sets CERTIFY_METRIC = 'speed', which is not a metric"):
        certified_metric(spec, problem=load_problem(spec))


@pytest.mark.parametrize(
    ("hooks", "message"),
    [
        ("CERTIFY_METRIC = 3", "CERTIFY_METRIC must be the name of one of the problem's metrics"),
        ('SENSITIVITY = {"vary": []}', "SENSITIVITY must be"),
        ('SENSITIVITY = {"vary": ["target"], "nominl": {}}', "unknown key(s) ['nominl']"),
        ('SENSITIVITY = {"vary": ["target"], "nominal": 1.0}', "got nominal 1.0"),
        ("figures = 3", "figures must be a function, got int"),
        ("run_figure = 'trajectories'", "run_figure must be a function, got str"),
    ],
)
def test_a_hook_of_the_wrong_kind_is_refused_naming_the_file(tmp_path, hooks, message):
    spec = problem_file(tmp_path, hooks)
    with pytest.raises(ValueError) as error:
        case_hooks(spec)
    assert message in str(error.value)
    assert "metric_problem.py" in str(error.value)


def test_every_hook_is_read(tmp_path):
    spec = problem_file(
        tmp_path,
        """
CERTIFY_METRIC = "miss"
SENSITIVITY = {"vary": ["target"]}

def figures(problem, designs, key):
    return {}

def run_figure(*args):
    return None
""",
    )
    hooks = case_hooks(spec)
    assert hooks.certify_metric == "miss"
    assert hooks.sensitivity == {"vary": ["target"]}
    assert hooks.figures.__name__ == "figures" and hooks.run_figure.__name__ == "run_figure"


def test_built_in_cases_name_their_metric():
    assert certified_metric("agv", problem=load_problem("agv")) == "max_estimation_error"
    assert certified_metric("toy") == "cost"
