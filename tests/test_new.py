"""`assay new`: the starter problem file loads, optimizes and certifies."""

import jax
import numpy as np
import pytest

import assay
from assay.cases import Case, certified_metric, load_case, load_problem
from assay.new import problem_template, write_problem_template


def test_written_problem_loads_optimizes_and_certifies(tmp_path):
    path = write_problem_template(tmp_path / "reach.py")
    assert path == tmp_path / "reach.py"
    problem = load_problem(f"{path}:make")
    assert problem.name == "reach"
    assert set(problem.metric_functions) == {"cost", "final_error"}
    # the file's CASE: `assay run`, `certify` and `sensitivity` bound the miss distance it
    # names, and the gains are named in reports and printed designs
    assert isinstance(load_case(f"{path}:make"), Case)
    assert certified_metric(f"{path}:make", problem=problem) == "final_error"
    assert problem.entry_names == ("kp", "kd")
    result = assay.optimize(problem, key=jax.random.key(0), samples=32, max_iterations=5)
    assert result.mean < result.initial_mean
    assert np.all(np.isfinite(np.asarray(problem.flatten(result.design))))
    certificate = assay.certify(
        problem,
        result.design,
        key=jax.random.key(1),
        metric="final_error",
        blocks=120,
        block_size=8,
        holdout=5,
    )
    assert certificate.failures == 0
    # 120 blocks reach the order statistic, so a bound is stated whatever the fit's regularity
    assert 0 < certificate.bound < np.inf
    assert certificate.statement.startswith("With 97% confidence")


def test_refuses_to_overwrite(tmp_path):
    path = tmp_path / "mine.py"
    path.write_text("# my work\n")
    with pytest.raises(ValueError, match="already exists"):
        write_problem_template(path)
    assert path.read_text() == "# my work\n"


def test_refuses_a_name_that_cannot_be_loaded(tmp_path):
    with pytest.raises(ValueError, match=r"must end in \.py.*mine\.py"):
        write_problem_template(tmp_path / "mine")
    with pytest.raises(ValueError, match="does not exist"):
        write_problem_template(tmp_path / "missing" / "mine.py")
    assert list(tmp_path.iterdir()) == []


def test_template_is_commented_and_names_the_problem():
    text = problem_template("arm 2")
    assert 'PROBLEM_NAME = "arm 2"' in text
    assert text.count("def make()") == 1
    comments = [line for line in text.splitlines() if line.strip().startswith("#")]
    assert len(comments) >= 5
    with pytest.raises(ValueError, match="non-empty"):
        problem_template("")
