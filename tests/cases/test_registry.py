"""`assay.cases`: the `Case` value, loading a case and its problem, the certified metric."""

import os
import subprocess
import sys
import warnings

import pytest

from assay.cases import (
    CASES,
    Case,
    SensitivityStudy,
    certified_metric,
    load_case,
    load_problem,
    toy,
)
from assay.cases import _module_name as module_name

FACTORY = """
import jax.numpy as jnp
import numpyro.distributions as dist
import assay
from assay.cases import Case, SensitivityStudy

def make(names=None):
    return assay.DesignProblem(
        jnp.array([0.0, 1.0]),
        exogenous={{"target": dist.Normal(1.0, 0.1), "wind": dist.Normal(0.0, 1.0)}},
        simulate=lambda theta, phi: theta[0] - phi["target"] + theta[1] * phi["wind"],
        cost=lambda error: error**2,
        metrics={{"miss": lambda error: jnp.abs(error)}},
        design_names=names,
    )

def make_other():
    return make()

{rest}
"""


def problem_file(tmp_path, rest="", name="metric_problem.py"):
    path = tmp_path / name
    path.write_text(FACTORY.format(rest=rest))
    return f"{path}:make"


# --- the value ----------------------------------------------------------------------------------


def test_a_case_keeps_its_fields_as_values():
    study = SensitivityStudy(vary=["noise"], nominal={"initial_state": 1.0})
    case = Case(toy.problem, certify_metric="peak", sensitivity=study, design_names=["gain"])
    assert case.factory is toy.problem and case.description == ""
    assert case.sensitivity.vary == ("noise",) and case.design_names == ("gain",)
    assert case.figures is None and case.run_figure is None
    with pytest.raises(TypeError):
        Case(toy.problem, "peak")  # everything but the factory is named


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"factory": 3}, "factory must be a function options -> DesignProblem, got int"),
        ({"certify_metric": ""}, "certify_metric must be the name of one of the problem's"),
        ({"certify_metric": 3}, "got 3"),
        ({"sensitivity": {"vary": ["noise"]}}, "sensitivity must be a SensitivityStudy or None"),
        ({"figures": "trajectories"}, "figures must be a function, got str"),
        ({"run_figure": 3}, "run_figure must be a function, got int"),
        ({"design_names": "gain"}, "design_names must be a list of non-empty names"),
        ({"design_names": ["k", ""]}, "design_names must be a list of non-empty names"),
        ({"design_names": ["k", "k"]}, "design_names must be distinct, got ['k', 'k']"),
        ({"description": None}, "description must be text, got None"),
    ],
)
def test_a_case_field_of_the_wrong_kind_is_refused(fields, message):
    arguments = {"factory": toy.problem, **fields}
    factory = arguments.pop("factory")
    with pytest.raises(ValueError) as error:
        Case(factory, **arguments)
    assert message in str(error.value)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"vary": []}, "vary must be a non-empty list of exogenous names, got []"),
        ({"vary": "noise"}, "got 'noise'"),
        ({"vary": ["noise", 3]}, "got ['noise', 3]"),
        ({"vary": ["noise"], "nominal": 1.0}, "nominal must map exogenous names to values"),
    ],
)
def test_a_study_of_the_wrong_kind_is_refused(fields, message):
    with pytest.raises(ValueError) as error:
        SensitivityStudy(**fields)
    assert message in str(error.value) and "SensitivityStudy(vary=" in str(error.value)


# --- built-in cases -----------------------------------------------------------------------------


def test_every_built_in_case_is_a_case_with_a_description():
    for name in CASES:
        case = load_case(name)
        assert isinstance(case, Case) and case.description, name
    assert certified_metric("agv", problem=load_problem("agv")) == "max_estimation_error"
    assert certified_metric("manipulation") == "cost" and certified_metric("toy") == "cost"
    assert load_case("manipulation").sensitivity.vary[0] == "friction_robot_ground"


def test_the_agv_design_entries_are_named():
    from assay.cases import agv

    assert load_case("agv").design_names == agv.DESIGN_NAMES
    assert load_problem("agv", variant="paper").entry_names == (
        "k_p",
        "v_scale",
        "b1x",
        "b1y",
        "b2x",
        "b2y",
    )


# --- problem files ------------------------------------------------------------------------------


def test_a_file_with_only_a_factory_is_a_case_without_hooks(tmp_path):
    spec = problem_file(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        case = load_case(spec)
    assert case.factory.__name__ == "make"
    assert (case.certify_metric, case.sensitivity, case.figures, case.run_figure) == (None,) * 4
    assert certified_metric(spec, problem=load_problem(spec)) == "cost"
    assert load_problem(spec).entry_names == ("theta[0]", "theta[1]")


def test_a_file_s_case_and_its_metric_rule(tmp_path):
    spec = problem_file(tmp_path, 'CASE = Case(make, certify_metric="miss")')
    problem = load_problem(spec)
    assert certified_metric(spec) == "miss"
    assert certified_metric(spec, "cost", problem) == "cost"
    with pytest.raises(ValueError, match=r"metric must be a metric of problem: \['cost', 'miss'\]"):
        certified_metric(spec, "speed", problem)


def test_a_case_metric_the_problem_lacks_is_named_as_the_case_s(tmp_path):
    spec = problem_file(tmp_path, 'CASE = Case(make, certify_metric="speed")')
    assert certified_metric(spec) == "speed"  # unchecked without the problem
    with pytest.raises(ValueError) as error:
        certified_metric(spec, problem=load_problem(spec))
    assert str(error.value).startswith(f"{spec}: the case certifies 'speed' (its certify_metric)")
    assert "['cost', 'miss']; set certify_metric to one of these" in str(error.value)


def test_every_field_of_a_file_s_case_is_read(tmp_path):
    spec = problem_file(
        tmp_path,
        """
def figures(problem, designs, key):
    return {}

def run_figure(*args):
    return None

CASE = Case(
    make,
    certify_metric="miss",
    sensitivity=SensitivityStudy(vary=["target"], nominal={"wind": 0.0}),
    figures=figures,
    run_figure=run_figure,
    design_names=["offset", "gain"],
)
""",
    )
    case = load_case(spec)
    assert case.certify_metric == "miss"
    assert case.sensitivity == SensitivityStudy(vary=("target",), nominal={"wind": 0.0})
    assert case.figures.__name__ == "figures" and case.run_figure.__name__ == "run_figure"
    # the case names the entries of the problems its factory builds
    assert load_problem(spec).entry_names == ("offset", "gain")
    assert load_problem(spec, names=("offset", "gain")).entry_names == ("offset", "gain")
    with pytest.raises(ValueError, match=r"names its design entries \['a', 'b'\] but the Case"):
        load_problem(spec, names=("a", "b"))


def test_a_file_s_case_serves_each_factory_of_the_file(tmp_path):
    spec = problem_file(tmp_path, 'CASE = Case(make, certify_metric="miss")')
    other = spec.replace(":make", ":make_other")
    case = load_case(other)
    assert case.factory.__name__ == "make_other" and case.certify_metric == "miss"
    assert load_case(spec).factory.__name__ == "make"


def test_design_names_of_another_size_are_refused(tmp_path):
    spec = problem_file(tmp_path, 'CASE = Case(make, design_names=["gain"])')
    with pytest.raises(ValueError, match="design_names must be 2 non-empty strings"):
        load_problem(spec)


def test_a_case_that_is_not_a_case_is_refused(tmp_path):
    spec = problem_file(tmp_path, 'CASE = {"certify_metric": "miss"}')
    with pytest.raises(ValueError, match=r"metric_problem.py: CASE must be an assay.cases.Case"):
        load_case(spec)


@pytest.mark.parametrize(
    ("rest", "message"),
    [
        (
            'CERTIFY_METRIC = "miss"\nCASE = Case(make)',
            "CERTIFY_METRIC = 'miss' is not read beside CASE, whose certify_metric is None",
        ),
        (
            'SENSITIVITY = {"vary": ["target"]}\nCASE = Case(make)',
            "SENSITIVITY is not read beside CASE, whose sensitivity varies nothing",
        ),
    ],
)
def test_a_loose_attribute_that_contradicts_the_case_is_refused(tmp_path, rest, message):
    with pytest.raises(ValueError, match=message):
        load_case(problem_file(tmp_path, rest))


def test_a_loose_attribute_that_agrees_with_the_case_is_accepted(tmp_path):
    rest = """
CERTIFY_METRIC = "miss"
SENSITIVITY = {"vary": ["target"], "nominal": {"wind": 0.0}}
CASE = Case(
    make, certify_metric=CERTIFY_METRIC, sensitivity=SensitivityStudy(**SENSITIVITY)
)
"""
    case = load_case(problem_file(tmp_path, rest))
    assert case.certify_metric == "miss" and case.sensitivity.vary == ("target",)


# --- files of older versions: loose attributes --------------------------------------------------

LOOSE = """
CERTIFY_METRIC = "miss"
SENSITIVITY = {"vary": ["target"], "nominal": {"wind": 0.0}}

def figures(problem, designs, key):
    return {}
"""


def test_loose_attributes_are_read_with_a_warning_that_says_what_to_write(tmp_path):
    spec = problem_file(tmp_path, LOOSE)
    with pytest.warns(FutureWarning) as caught:
        case = load_case(spec)
    assert len(caught) == 1
    message = str(caught[0].message)
    assert "defines CERTIFY_METRIC, SENSITIVITY, figures as module attributes" in message
    assert "from assay.cases import Case, SensitivityStudy" in message
    written = (
        "CASE = Case(make, certify_metric=CERTIFY_METRIC, "
        "sensitivity=SensitivityStudy(**SENSITIVITY), figures=figures)"
    )
    assert written in message
    assert case.certify_metric == "miss" and case.figures.__name__ == "figures"
    assert case.sensitivity == SensitivityStudy(vary=["target"], nominal={"wind": 0.0})
    # the text it suggests is a case that says the same
    migrated = problem_file(tmp_path, LOOSE + written, name="migrated.py")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = load_case(migrated)
    assert again.sensitivity == case.sensitivity and again.certify_metric == case.certify_metric


def test_making_the_problem_of_a_file_with_loose_attributes_says_nothing(tmp_path):
    spec = problem_file(tmp_path, LOOSE)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_problem(spec).name == "problem"


@pytest.mark.parametrize(
    ("rest", "message"),
    [
        ("CERTIFY_METRIC = 3", "CERTIFY_METRIC must be the name of one of the problem's metrics"),
        ('SENSITIVITY = {"vary": []}', "SENSITIVITY must be"),
        ('SENSITIVITY = {"vary": ["target"], "nominl": {}}', "unknown key(s) ['nominl']"),
        ('SENSITIVITY = {"vary": ["target"], "nominal": 1.0}', "got nominal 1.0"),
        ("figures = 3", "figures must be a function, got int"),
        ("run_figure = 'trajectories'", "run_figure must be a function, got str"),
    ],
)
def test_a_loose_attribute_of_the_wrong_kind_is_refused_naming_the_file(tmp_path, rest, message):
    spec = problem_file(tmp_path, rest)
    with pytest.raises(ValueError) as error:
        load_case(spec)
    assert message in str(error.value)
    assert "metric_problem.py" in str(error.value)


# --- the name of a file's module ----------------------------------------------------------------


def test_a_file_s_module_has_the_same_name_in_every_process(tmp_path):
    path = tmp_path / "problem.py"
    code = (
        "import sys; from pathlib import Path; from assay.cases import _module_name; "
        "print(_module_name(Path(sys.argv[1])))"
    )
    # another process, whose str hashes differ from this one's
    seed = "1" if os.environ.get("PYTHONHASHSEED") != "1" else "2"
    printed = subprocess.run(
        [sys.executable, "-c", code, str(path)],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "PYTHONHASHSEED": seed},
    ).stdout.strip()
    assert printed == module_name(path)
    assert module_name(path) != module_name(tmp_path / "other.py")
    assert module_name(path) == module_name(tmp_path / "." / "problem.py")
