import json
import os
import signal
import subprocess
import sys

import pytest

from assay import __version__
from assay.cli import main


def run(capsys, *argv):
    status = main(list(argv))
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def test_version_and_help():
    completed = subprocess.run(
        [sys.executable, "-m", "assay.cli", "--version"], capture_output=True, text=True
    )
    assert completed.returncode == 0
    assert completed.stdout.strip() == f"assay {__version__}"
    completed = subprocess.run(
        [sys.executable, "-m", "assay.cli", "--help"], capture_output=True, text=True
    )
    assert completed.returncode == 0
    assert "optimize" in completed.stdout


def test_cases_lists_the_built_in_cases(capsys):
    status, out, _ = run(capsys, "cases")
    assert status == 0
    assert "agv" in out and "toy" in out


@pytest.mark.parametrize("where", ["before", "after"])
def test_quiet_goes_before_or_after_the_command(where):
    from assay.cli import build_parser

    argv = ["--quiet", "cases"] if where == "before" else ["cases", "--quiet"]
    assert build_parser().parse_args(argv).quiet is True
    assert build_parser().parse_args(["cases"]).quiet is False


def test_optimize_writes_a_run_directory(capsys, tmp_path):
    status, out, _ = run(capsys, "--quiet", "optimize", "toy", "--out", str(tmp_path))
    assert status == 0
    assert "optimized" in out
    design = json.loads((tmp_path / "design.json").read_text())
    assert design["case"] == "toy" and len(design["flat"]) == 1
    history = (tmp_path / "history.csv").read_text().splitlines()
    assert history[0].startswith("iteration,objective,mean,variance")
    summary = json.loads((tmp_path / "optimize.json").read_text())
    assert summary["optimized"]["objective"] < summary["initial"]["objective"]
    assert len(history) == summary["iterations"] + 1


def test_optimize_with_a_tail_risk_prints_each_term_in_and_out_of_sample(capsys, tmp_path):
    argv = ["--quiet", "optimize", "toy", "--samples", "64", "--risk", "mean + cvar(0.9, peak)"]
    status, out, _ = run(capsys, *argv, "--out", str(tmp_path))
    assert status == 0
    assert "objective: mean + cvar(0.9, peak)" in out
    assert "cvar(0.9, peak), held out" in out
    summary = json.loads((tmp_path / "optimize.json").read_text())
    assert summary["risk"] == "mean + cvar(0.9, peak)"
    assert set(summary["held_out"]) == {"initial", "optimized"}


def test_a_risk_that_does_not_parse_is_shown_with_a_caret(capsys, tmp_path, no_work):
    status, _, err = run(
        capsys, "optimize", "toy", "--risk", "mean + cvar(0.9", "--out", str(tmp_path / "r")
    )
    assert status == 2 and "Traceback" not in err
    assert err.startswith("assay: error: --risk must be a risk of the cost and metrics")
    assert "column 16" in err and err.rstrip().endswith("^")


def test_optimize_a_problem_file_with_an_option(capsys, tmp_path, target_problem):
    path = target_problem()
    for argv, target in [([], 3.0), (["--option", "target = 1.5"], 1.5)]:
        out = tmp_path / f"run-{target}"
        status, _, _ = run(capsys, "--quiet", "optimize", f"{path}:make", *argv, "--out", str(out))
        assert status == 0
        design = json.loads((out / "design.json").read_text())
        assert design["flat"][0] == pytest.approx(target, abs=0.05)
    assert design["options"] == {"target": 1.5}


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["optimize", "nowhere"], "unknown case"),
        (["optimize", "missing.py:make"], "does not exist"),
        (["optimize", "toy", "--samples", "1"], "--samples must be enough runs for the risk"),
        (["optimize", "toy", "--variant", "paper"], "does not take"),
        (["optimize", "toy", "--option", "speed=2"], "does not take the option(s) ['speed']"),
        (["optimize", "toy", "--option", "network_key"], "--option takes NAME=VALUE"),
    ],
)
def test_bad_input_is_one_line_and_status_2(capsys, tmp_path, argv, message):
    status, _, err = run(capsys, *argv, "--out", str(tmp_path))
    assert status == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_sweep_tabulates_one_optimization_per_seed(capsys, tmp_path):
    out = tmp_path / "sweep.json"
    status, printed, _ = run(
        capsys, "--quiet", "sweep", "toy", "--seeds", "0..2", "--samples", "32", "--out", str(out)
    )
    assert status == 0
    rows = json.loads(out.read_text())["rows"]
    assert [row["seed"] for row in rows] == [0, 1, 2]
    assert all(row["status"] == "converged" for row in rows)
    assert "best: seed" in printed


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["sweep", "toy", "--seeds", "zero"], "--seeds takes"),
        (["certify", "toy", "--address", "auto"], "--address needs --executor ray"),
    ],
)
def test_sweep_and_executor_input_errors(capsys, argv, message):
    status, _, err = run(capsys, *argv)
    assert status == 2 and message in err


def test_sensitivity_command_writes_a_certificate(capsys, tmp_path):
    sizes = ["--blocks", "20", "--block-size", "10", "--holdout", "5", "--out", str(tmp_path)]
    status, printed, _ = run(capsys, "--quiet", "sensitivity", "toy", *sizes)
    assert status == 0 and "slope" in printed
    saved = json.loads((tmp_path / "certificate-sensitivity.json").read_text())
    assert saved["kind"] == "sensitivity"
    assert printed.count(saved["statement"]) == 1
    status, _, err = run(capsys, "sensitivity", "toy", "--vary", "noise", *sizes)
    assert status == 2 and "nominal values are needed" in err


def test_certify_in_single_precision(capsys, tmp_path):
    sizes = ["--blocks", "20", "--block-size", "10", "--holdout", "0", "--out", str(tmp_path)]
    status, _, _ = run(capsys, "--quiet", "certify", "toy", "--precision", "single", *sizes)
    assert status == 0
    saved = json.loads((tmp_path / "certificate-worst-case.json").read_text())
    assert saved["provenance"]["precision"] == "single"
    with pytest.raises(SystemExit) as stopped:
        run(capsys, "certify", "toy", "--precision", "half", *sizes)
    assert stopped.value.code == 2 and "invalid choice: 'half'" in capsys.readouterr().err


def raise_interrupt():
    raise KeyboardInterrupt


def send_sigterm():
    os.kill(os.getpid(), signal.SIGTERM)


@pytest.mark.parametrize("stop", [raise_interrupt, send_sigterm], ids=["ctrl-c", "sigterm"])
def test_coverage_keeps_finished_parents_and_resumes(capsys, tmp_path, monkeypatch, stop):
    import importlib

    study_module = importlib.import_module("assay.certify.coverage")

    out = tmp_path / "coverage.json"
    argv = ["--quiet", "coverage", "--parents", "gev0,normal", "--repetitions", "4"]
    argv += ["--blocks", "20", "--block-size", "50", "--out", str(out)]
    real_study = study_module.coverage_study
    studied = []

    def interrupted(parent, **kwargs):
        studied.append(parent)
        if parent == "normal":
            stop()
        return real_study(parent, **kwargs)

    monkeypatch.setattr(study_module, "coverage_study", interrupted)
    handler = signal.getsignal(signal.SIGTERM)
    status, _, err = run(capsys, *argv)
    assert status == 130 and "the same command resumes" in err
    assert list(json.loads(out.read_text())) == ["gev0"]
    assert signal.getsignal(signal.SIGTERM) == handler

    def counted(parent, **kwargs):
        studied.append(parent)
        return real_study(parent, **kwargs)

    monkeypatch.setattr(study_module, "coverage_study", counted)
    studied.clear()
    status, stdout, _ = run(capsys, *argv)
    assert status == 0 and studied == ["normal"]
    saved = json.loads(out.read_text())
    assert sorted(saved) == ["gev0", "normal"]
    assert "gev0" in stdout and "normal" in stdout and "guarded (stated)" in stdout

    # A parent studied alone has the key it had beside another: the store serves it.
    studied.clear()
    status, _, _ = run(capsys, *argv[:3], "normal", *argv[4:])
    assert status == 0 and studied == []

    # Another seed does not match the store: refused before any work, saying what to do.
    saved_text = out.read_text()
    status, _, err = run(capsys, *argv[:-2], "--seed", "1", "--out", str(out))
    assert status == 2 and studied == []
    assert "seed 0 (not 1)" in err and "delete the file or choose another --out" in err
    assert out.read_text() == saved_text


# --- arguments are checked before any work ------------------------------------------------------


@pytest.fixture
def no_work(monkeypatch):
    """Fails the test if an optimization, a certification or a GEV fit starts."""
    import importlib

    def refuse(*args, **kwargs):
        raise AssertionError("work started before the arguments were checked")

    evaluator = importlib.import_module("assay.optimize.evaluator")
    monkeypatch.setattr(evaluator.Evaluator, "__init__", refuse)
    for module, name in [
        ("assay.certify.certificate", "block_maxima"),
        ("assay.certify.certificate", "slope_maxima"),
        ("assay.certify.coverage", "coverage_study"),
        ("assay.certify.gev", "fit_gev"),
    ]:
        monkeypatch.setattr(importlib.import_module(module), name, refuse)


def refused(capsys, argv, message):
    status, _, err = run(capsys, *argv)
    assert status == 2, err
    assert message in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    return err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--blocks", "-5"], "--blocks must be an integer >= 10 (a GEV fit needs at least 10"),
        (["--block-size", "0"], "--block-size must be an integer >= 1"),
        (["--holdout", "3"], "--holdout must be 0 (no soundness tests) or an integer >= 5"),
        (["--samples", "0"], "--samples must be an integer >= 1, got 0"),
        (["--samples", "1"], "--samples must be enough runs for the risk mean + 0.1*variance"),
        (["--variance-weight", "-1"], "--variance-weight must be a finite number >= 0"),
        (["--max-iterations", "0"], "--max-iterations must be an integer >= 1"),
        (["--seed", "-1"], "--seed must be an integer in [0, 2**63), got -1"),
        (["--metric", "speed"], "--metric must be a metric of toy: ['cost', 'peak'], got 'speed'"),
        (["--option", "gain=[1, 2]"], "--option must be a table of the case's factory options"),
        (["--option", "gain=2"], "does not take the option(s) ['gain']"),
    ],
)
@pytest.mark.parametrize("command", ["run", "ablate"])
def test_run_and_ablate_refuse_bad_settings_before_any_work(
    capsys, tmp_path, no_work, command, argv, message
):
    out = tmp_path / "run"
    refused(capsys, [command, "toy", *argv, "--out", str(out)], message)
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        (
            'method = "BFGS"',
            "method must be one of ['L-BFGS-B', 'SLSQP', 'trust-constr', 'adam', "
            "'cma-es+L-BFGS-B']",
        ),
        ('fit = "map"', 'fit must be "mle" (maximum likelihood) or "bayes" (NUTS)'),
        ("content = 1.5", "content must be a number in (0, 1), e.g. 0.97, got 1.5"),
        ("confidence = 0", "confidence must be a number in (0, 1)"),
        ("blocks = 10.5", "blocks must be an integer >= 10"),
        ('gradient = "cd"', 'gradient must be "ad" (automatic differentiation) or "fd"'),
        ("options = 3", "options must be a table of the case's factory options"),
    ],
)
def test_run_refuses_a_bad_config_file_naming_the_file(capsys, tmp_path, no_work, setting, message):
    config = tmp_path / "run.toml"
    config.write_text(f'case = "toy"\n{setting}\n')
    out = tmp_path / "run"
    err = refused(capsys, ["run", "--config", str(config), "--out", str(out)], message)
    assert str(config) in err
    assert not out.exists()


def test_run_names_the_output_folder_it_cannot_write(capsys, tmp_path, no_work):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    refused(capsys, ["run", "toy", "--out", str(blocker)], "--out must be a folder assay can")
    refused(capsys, ["run", "toy", "--out", str(blocker / "run")], f"({blocker} is a file)")
    assert sorted(tmp_path.iterdir()) == [blocker] and blocker.read_text() == "not a folder"


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into any folder")
def test_run_refuses_a_folder_it_may_not_write(capsys, tmp_path, no_work):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    refused(capsys, ["run", "toy", "--out", str(locked / "run")], "is not writable")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--samples", "0"], "--samples must be an integer >= 1"),
        (["--max-iterations", "0"], "--max-iterations must be an integer >= 1"),
        (["--variance-weight", "nan"], "--variance-weight must be a finite number >= 0"),
        (["--seed", "-3"], "--seed must be an integer in [0, 2**63)"),
        (["--risk", "cvar(0.99)", "--samples", "64"], "tail holds 0.64 runs"),
        (["--risk", "mean", "--variance-weight", "0.1"], "give one of the two"),
    ],
)
def test_optimize_refuses_bad_settings_before_any_work(capsys, tmp_path, no_work, argv, message):
    out = tmp_path / "run"
    refused(capsys, ["optimize", "toy", *argv, "--out", str(out)], message)
    assert not out.exists()


def test_optimize_refuses_an_output_that_is_a_file(capsys, tmp_path, no_work):
    blocker = tmp_path / "design.json"
    blocker.write_text("{}")
    refused(capsys, ["optimize", "toy", "--out", str(blocker)], "it is a file")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--samples", "0"], "--samples must be an integer >= 1"),
        (["--seeds=-1..2"], "--seeds must be integers in [0, 2**63), got [-1]"),
    ],
)
def test_sweep_refuses_bad_settings_before_any_work(capsys, tmp_path, no_work, argv, message):
    out = tmp_path / "sweep.json"
    refused(capsys, ["sweep", "toy", *argv, "--out", str(out)], message)
    assert list(tmp_path.iterdir()) == []


def test_sweep_refuses_a_store_that_is_a_folder(capsys, tmp_path, no_work):
    refused(capsys, ["sweep", "toy", "--out", str(tmp_path)], "(it is a folder)")


@pytest.mark.parametrize(
    ("command", "argv", "message"),
    [
        ("certify", ["--level", "1.5"], "--level must be a number in (0, 1), e.g. 0.97, got 1.5"),
        ("certify", ["--blocks", "5"], "--blocks must be an integer >= 10"),
        ("certify", ["--block-size", "0"], "--block-size must be an integer >= 1"),
        ("certify", ["--holdout", "2"], "--holdout must be 0 (no soundness tests) or"),
        ("certify", ["--seed", "-1"], "--seed must be an integer in [0, 2**63)"),
        ("certify", ["--metric", "speed"], "--metric must be a metric of toy: ['cost', 'peak']"),
        ("certify", ["--design", "nowhere.json"], "design file nowhere.json does not exist"),
        ("sensitivity", ["--level", "0"], "--level must be a number in (0, 1)"),
        (
            "sensitivity",
            ["--vary", "noise,nose"],
            "--vary must be comma-separated exogenous names of toy: ['initial_state', 'noise']",
        ),
    ],
)
def test_certify_and_sensitivity_refuse_bad_settings_before_any_work(
    capsys, tmp_path, no_work, command, argv, message
):
    out = tmp_path / "certificate"
    refused(capsys, [command, "toy", *argv, "--out", str(out)], message)
    assert not out.exists()


def test_a_sensitivity_refused_by_the_library_leaves_no_folder(capsys, tmp_path):
    # The missing nominal values are found by `sensitivity` itself, before any block runs;
    # the command makes no folder of its own, so nothing is left behind.
    out = tmp_path / "certificate"
    sizes = ["--blocks", "20", "--block-size", "10", "--holdout", "5"]
    refused(capsys, ["sensitivity", "toy", "--vary", "noise", *sizes, "--out", str(out)], "nominal")
    assert not out.exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--parents", "gev0,nrmal"], "--parents: unknown parent(s) ['nrmal']; the known parents"),
        (["--parents", "gev0, gev0"], "--parents names ['gev0'] more than once"),
        (["--parents", ","], "--parents: no parent named"),
        (["--level", "1"], "--level must be a number in (0, 1)"),
        (["--blocks", "9"], "--blocks must be an integer >= 10"),
        (["--repetitions", "0"], "--repetitions must be an integer >= 1"),
    ],
)
def test_coverage_refuses_bad_settings_before_any_work(capsys, tmp_path, no_work, argv, message):
    out = tmp_path / "coverage.json"
    err = refused(capsys, ["coverage", *argv, "--out", str(out)], message)
    if "unknown parent" in message:
        from assay.certify.coverage import PARENTS

        assert str(sorted(PARENTS)) in err
    assert list(tmp_path.iterdir()) == []


def test_coverage_parents_may_have_spaces_and_default_to_all():
    from assay._cli_args import parents

    known = ["normal", "gev0", "uniform"]
    assert parents(" gev0 , normal,", known) == ["gev0", "normal"]
    assert parents(None, known) == sorted(known)


# --- fit-gev: which rows are wrong --------------------------------------------------------------


def test_fit_gev_names_the_rows_that_are_nan_or_infinite(tmp_path, capsys, no_work):
    values = [str(1.0 + 0.1 * i) for i in range(20)]
    values[2], values[16], values[18] = "nan", "inf", "-Infinity"
    path = tmp_path / "maxima.csv"
    path.write_text("maxima\n" + "\n".join(values) + "\n")
    err = refused(
        capsys, ["fit-gev", str(path)], "rows 3, 17, 19 of column 'maxima' are NaN or infinite"
    )
    assert str(path) in err


def test_fit_gev_counts_data_rows_from_1_with_empty_cells_and_blank_lines(
    tmp_path, capsys, no_work
):
    # Data rows 1..12 of column b; row 2's b is empty, row 5 is a blank line, row 9 is NaN.
    rows = [f"{i},{1.0 + i}" for i in range(1, 13)]
    rows[1], rows[4], rows[8] = "2,", "", "9,NaN"
    path = tmp_path / "maxima.csv"
    path.write_text("a,b\n" + "\n".join(rows) + "\n")
    refused(
        capsys, ["fit-gev", str(path), "--column", "b"], "row 9 of column 'b' is NaN or infinite"
    )


def test_fit_gev_names_the_rows_that_are_not_numbers(tmp_path, capsys, no_work):
    values = [str(i) for i in range(15)]
    values[0], values[6] = "high", "1,5"
    path = tmp_path / "maxima.csv"
    path.write_text("maxima\n" + "\n".join(f'"{v}"' for v in values) + "\n")
    refused(capsys, ["fit-gev", str(path)], "rows 1, 7 of column 'maxima' are not numbers")
    path.write_text("maxima\n" + "\n".join(["nan"] * 30) + "\n")
    refused(capsys, ["fit-gev", str(path)], "rows 1, 2, 3, 4, 5, 6, 7, 8, 9, 10 and 20 more of")


def test_fit_gev_checks_the_level_before_reading(tmp_path, capsys, no_work):
    refused(capsys, ["fit-gev", str(tmp_path / "none.csv"), "--level", "1.2"], "--level must be")
    refused(capsys, ["fit-gev", str(tmp_path)], f"cannot read {tmp_path}")


def test_fit_gev_fits_with_the_fit_key_of_a_run(tmp_path, capsys, monkeypatch):
    import importlib

    import jax

    from assay import _keys

    gev = importlib.import_module("assay.certify.gev")
    seen = []
    real = gev.fit_gev

    def spy(data, method, key=None, **kwargs):
        seen.append(key)
        return real(data, method, key=key, **kwargs)

    monkeypatch.setattr(gev, "fit_gev", spy)
    path = tmp_path / "maxima.csv"
    path.write_text("m\n" + "\n".join(str(1.0 + 0.37 * (i % 7) + 0.01 * i) for i in range(30)))
    assert main(["fit-gev", str(path), "--seed", "3", "--json"]) == 0
    expected = jax.random.key_data(_keys.fit_key(3))
    assert (jax.random.key_data(seen[0]) == expected).all()


def test_certify_counts_the_runs_above_a_given_threshold(tmp_path, capsys):
    out = tmp_path / "certify"
    code = main(
        [
            "certify",
            "toy",
            "--blocks",
            "20",
            "--block-size",
            "20",
            "--holdout",
            "0",
            "--threshold",
            "1.5",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0
    saved = json.loads((out / "certificate-worst-case.json").read_text())
    assert saved["exceedances"]["threshold"] == 1.5
    assert saved["exceedances"]["samples"] == 400
    assert "runs above threshold" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["certify", "toy", "--threshold", "high", "--out", str(tmp_path / "x")])


# --- one rule for the certified metric ----------------------------------------------------------

METRIC_PROBLEM = """
import jax.numpy as jnp
import numpyro.distributions as dist
import assay
from assay.cases import Case

def make():
    return assay.DesignProblem(
        jnp.array([0.5]),
        exogenous={{"target": dist.Normal(1.0, 0.1)}},
        simulate=lambda theta, phi: theta[0] - phi["target"],
        cost=lambda error: error**2,
        metrics={{"miss": lambda error: jnp.abs(error)}},
    )

CASE = Case(make, certify_metric={metric!r})
"""

TINY = ["--blocks", "20", "--block-size", "10", "--holdout", "0", "--quiet"]


def metric_problem(tmp_path, metric="miss"):
    path = tmp_path / "metric_problem.py"
    path.write_text(METRIC_PROBLEM.format(metric=metric))
    return f"{path}:make"


@pytest.mark.parametrize("command", ["certify", "sensitivity"])
def test_certify_and_sensitivity_certify_the_case_s_metric_unless_told(capsys, tmp_path, command):
    spec = metric_problem(tmp_path)
    kind = "worst-case" if command == "certify" else "sensitivity"
    for given, expected in [([], "miss"), (["--metric", "cost"], "cost")]:
        out = tmp_path / f"out-{expected}"
        status, _, err = run(capsys, command, spec, *given, *TINY, "--out", str(out))
        assert status == 0, err
        assert json.loads((out / f"certificate-{kind}.json").read_text())["metric"] == expected


def test_run_and_certify_agree_on_the_metric(tmp_path):
    from assay.pipeline import RunConfig

    spec = metric_problem(tmp_path)
    assert RunConfig(case=spec).certified_metric() == "miss"
    assert RunConfig(case=spec, metric="cost").certified_metric() == "cost"


@pytest.mark.parametrize("command", ["run", "certify", "sensitivity"])
def test_a_case_metric_the_problem_lacks_is_refused_before_any_work(
    capsys, tmp_path, no_work, command
):
    spec = metric_problem(tmp_path, metric="speed")
    out = tmp_path / "out"
    refused(capsys, [command, spec, "--out", str(out)], "the case certifies 'speed'")
    assert not out.exists()


def test_every_command_says_the_same_about_the_metric():
    from assay.cli import build_parser

    commands = build_parser()._subparsers._group_actions[0].choices
    helps = {
        name: action.help
        for name, command in commands.items()
        for action in command._actions
        if "--metric" in action.option_strings
    }
    assert sorted(helps) == [
        "ablate",
        "certify",
        "failure-probability",
        "falsify",
        "repair",
        "run",
        "sensitivity",
    ]
    assert len(set(helps.values())) == 1 and "certify_metric, else cost" in helps["run"]


def test_every_option_has_help_text():
    from assay.cli import build_parser

    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices
    missing = [
        f"{name} {action.dest}"
        for name, command in [("assay", parser), *commands.items()]
        for action in command._actions
        if not action.help
    ]
    assert missing == []


def test_executors_come_with_import_assay():
    completed = subprocess.run(
        [sys.executable, "-c", "import assay; print(assay.executors.RayExecutor.__name__)"],
        capture_output=True,
        text=True,
    )
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.strip() == "RayExecutor"


# --- the optimized design, by names -------------------------------------------------------------

BOUNDED_PROBLEM = """
import jax.numpy as jnp
import numpyro.distributions as dist
import assay

def make():
    return assay.DesignProblem(
        {"gains": jnp.array([0.0, 0.0])},
        exogenous={"target": dist.Normal(jnp.array([3.0, 0.5]), 0.1).to_event(1)},
        simulate=lambda theta, phi: theta["gains"] - phi["target"],
        cost=lambda error: jnp.sum(error**2),
        lower={"gains": jnp.array([-1.0, -1.0])},
        upper={"gains": jnp.array([1.0, 1.0])},
    )
"""


def test_optimize_prints_the_design_by_names_and_flags_a_bound(capsys, tmp_path):
    path = tmp_path / "bounded.py"
    path.write_text(BOUNDED_PROBLEM)
    out = tmp_path / "run"
    status, printed, _ = run(capsys, "--quiet", "optimize", f"{path}:make", "--out", str(out))
    assert status == 0
    rows = {line.split()[0]: line.split() for line in printed.splitlines() if "gains[" in line}
    # gains[0] wants 3 but stops at its upper bound 1; gains[1] reaches 0.5 inside the box
    assert rows["gains[0]"][1:] == ["0", "1", "-1", "1", "upper"]
    assert float(rows["gains[1]"][2]) == pytest.approx(0.5, abs=0.02)
    assert len(rows["gains[1]"]) == 5  # no bound flagged
    assert "at a bound: gains[0] (upper); the optimum may lie beyond" in printed


def test_at_bounds_tolerance_is_relative_to_the_box(tmp_path):
    import jax.numpy as jnp
    import numpyro.distributions as dist

    import assay
    from assay.progress import AT_BOUND_TOLERANCE, at_bounds

    problem = assay.DesignProblem(
        jnp.array([1.0, 1.0, 200.0]),
        exogenous={"a": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: theta * phi["a"],
        cost=lambda trace: jnp.sum(trace**2),
        lower=jnp.array([0.0, 0.0, 100.0]),
        upper=jnp.array([1000.0, jnp.inf, jnp.inf]),
    )
    inside = 2 * AT_BOUND_TOLERANCE
    design = jnp.array([1000.0 * inside / 4, inside, 100.0 * (1 + inside)])
    # entry 0: within 1e-6 of a box 1000 wide; entries 1 and 2 (open above): of max(1, |bound|)
    assert at_bounds(problem, design) == ["lower", "", ""]
    near = jnp.array([999.9995, 0.5e-6, 100.00005])
    assert at_bounds(problem, near) == ["upper", "lower", "lower"]


# --- default folders and files left behind -------------------------------------------------------


def test_certify_default_folders_differ_between_designs(capsys, tmp_path, monkeypatch):
    import jax.numpy as jnp

    from assay.cases import load_problem
    from assay.runs import save_design

    monkeypatch.chdir(tmp_path)
    problem = load_problem("toy")
    save_design(tmp_path / "design.json", problem, jnp.array([2.0]), "toy", {})
    assert run(capsys, "certify", "toy", *TINY)[0] == 0
    assert run(capsys, "certify", "toy", "--design", "design.json", *TINY)[0] == 0
    folders = sorted((tmp_path / "runs").iterdir())
    assert len(folders) == 2 and all(f.name.startswith("certify-toy-") for f in folders)
    hashes = {
        json.loads((f / "certificate-worst-case.json").read_text())["provenance"]["design_hash"]
        for f in folders
    }
    assert len(hashes) == 2
    # the same command again finds its own folder (and its blocks)
    status, printed, _ = run(capsys, "certify", "toy", "--design", "design.json", *TINY)
    assert status == 0 and len(list((tmp_path / "runs").iterdir())) == 2
    assert any(str(f.relative_to(tmp_path)) in printed for f in folders)


# --- sensitivity over names of different scales -------------------------------------------------

SCALES_PROBLEM = """
import jax.numpy as jnp
import numpyro.distributions as dist
import assay

def make():
    return assay.DesignProblem(
        jnp.array([1.0]),
        exogenous={"mass": dist.Uniform(0.9, 1.1), "push": dist.Normal(0.0, 5.0)},
        simulate=lambda theta, phi: theta[0] * phi["push"] / phi["mass"],
        cost=lambda trace: trace**2,
    )
"""


def test_sensitivity_over_every_name_of_different_scales_is_refused(capsys, tmp_path, monkeypatch):
    path = tmp_path / "scales.py"
    path.write_text(SCALES_PROBLEM)
    monkeypatch.chdir(tmp_path)
    # mass: 0.2 / sqrt(12) = 0.0577; push: 5; 86.6x apart
    err = refused(capsys, ["sensitivity", f"{path}:make", *TINY], "differ by 86.6x, more than 10x")
    assert "(mass 0.0577, push 5)" in err and "--vary mass,push" in err
    assert list(tmp_path.iterdir()) == [path]
    out = tmp_path / "chosen"
    status, printed, err = run(
        capsys, "sensitivity", f"{path}:make", "--vary", "mass,push", *TINY, "--out", str(out)
    )
    assert status == 0, err
    saved = json.loads((out / "certificate-sensitivity.json").read_text())
    norm = "Euclidean over the entries of mass, push, unweighted (scales: mass 0.0577, push 5)"
    assert saved["provenance"]["slope_norm"] == norm
    assert "the scales differ by 86.6x (names chosen by --vary)" in printed


def test_sensitivity_says_which_norm_it_takes(capsys, tmp_path):
    # toy's scales, 0.1 and 1, are 10x apart: at the limit, accepted
    status, printed, _ = run(capsys, "sensitivity", "toy", *TINY, "--out", str(tmp_path / "out"))
    assert status == 0
    expected = "Euclidean over the entries of initial_state, noise, unweighted (scales: "
    assert f"||Δφ||: {expected}initial_state 0.1, noise 1)\n" in printed


@pytest.mark.parametrize(
    "argv",
    [
        ["certify", "toy", "--metric", "speed"],
        ["certify", "toy", "--design", "nowhere.json"],
        ["sensitivity", "toy", "--vary", "nose"],
        ["optimize", "toy", "--samples", "0"],
        ["run", "toy", "--blocks", "5"],
        ["coverage", "--blocks", "9"],
    ],
)
def test_a_command_refused_with_its_default_folder_leaves_no_files(
    capsys, tmp_path, monkeypatch, no_work, argv
):
    monkeypatch.chdir(tmp_path)
    status, _, err = run(capsys, *argv)
    assert status == 2 and len(err.strip().splitlines()) == 1, err
    assert list(tmp_path.iterdir()) == []


# --- a design file whose problem's code changed -------------------------------------------------


def test_certify_refuses_a_design_of_changed_code_unless_allowed(capsys, tmp_path):
    import jax.numpy as jnp

    from assay.cases import load_problem
    from assay.runs import save_design

    spec = metric_problem(tmp_path)
    save_design(tmp_path / "design.json", load_problem(spec), jnp.array([0.75]), spec, {})
    source = tmp_path / "metric_problem.py"
    source.write_text(source.read_text().replace("error**2", "2.0 * error**2"))
    argv = ["certify", spec, "--design", str(tmp_path / "design.json"), *TINY]
    status, _, err = run(capsys, *argv, "--out", str(tmp_path / "refused"))
    assert status == 2 and "allow_code_change" in err
    assert not (tmp_path / "refused").exists()
    out = tmp_path / "allowed"
    status, _, err = run(capsys, *argv, "--allow-code-change", "--out", str(out))
    assert status == 0, err
    provenance = json.loads((out / "certificate-worst-case.json").read_text())["provenance"]
    assert provenance["design_file_code_changes"]
    assert any("cost" in change for change in provenance["design_file_code_changes"])


def test_the_batteries_the_command_offers_are_the_librarys():
    from assay.certify.coverage import BATTERIES
    from assay.cli import BATTERY_NAMES

    assert tuple(BATTERIES) == BATTERY_NAMES
    from assay.cli import FAILURE_METHODS, FALSIFY_METHODS
    from assay.failure import METHODS
    from assay.failure.falsify import METHODS as SEARCHES

    assert FAILURE_METHODS == METHODS and FALSIFY_METHODS == SEARCHES


def test_failure_probability_of_a_run_design(capsys, tmp_path):
    import math

    import jax

    import assay
    from assay._keys import failure_key
    from assay.cases import certified_metric, toy

    status, _, _ = run(capsys, "--quiet", "optimize", "toy", "--out", str(tmp_path))
    assert status == 0
    argv = ["failure-probability", "toy", "--design", str(tmp_path / "design.json")]
    argv += ["--metric", "peak", "--threshold", "1.4", "--simulations", "4000"]
    status, printed, _ = run(capsys, *argv, "--json")
    assert status == 0
    record = json.loads(printed)
    # The command counts on the design of the run, with the key of its seed.
    problem = toy.problem()
    design = json.loads((tmp_path / "design.json").read_text())["flat"]
    direct = assay.failure_probability(
        problem,
        jax.numpy.asarray(design),
        key=failure_key(0),
        metric="peak",
        threshold=1.4,
        simulations=4000,
    )
    assert record == json.loads(json.dumps(direct.to_dict()))
    assert record["exact"] and math.isclose(record["estimate"], record["failures"] / 4000)
    status, printed, _ = run(capsys, *argv)
    assert status == 0 and "P(peak > 1.4) = " in printed and "95% exact interval" in printed
    status, _, err = run(capsys, *argv, "--method", "subset", "--confidence", "1.5")
    assert status == 2 and "confidence must be in (0, 1)" in err
    # Without --metric, the metric the case certifies, as in assay certify.
    status, printed, _ = run(capsys, *argv[:4], *argv[6:])
    assert status == 0 and f"P({certified_metric('toy')} > 1.4) = " in printed


def test_falsify_writes_the_failing_draws_and_their_modes(capsys, tmp_path):
    import numpy as np

    out = tmp_path / "search"
    argv = ["falsify", "toy", "--metric", "peak", "--threshold", "1.4", "--chains", "8"]
    status, printed, _ = run(capsys, *argv, "--steps", "64", "--out", str(out))
    assert status == 0 and "modes" in printed and f"wrote {out}/" in printed
    modes = json.loads((out / "failure_modes.json").read_text())
    with np.load(out / "failing_draws.npz") as draws:
        values, labels = draws["values"], draws["labels"]
        names = sorted(name for name in draws.files if name.startswith("exogenous."))
        rows = {draws[name].shape[0] for name in names}
    assert modes["failures"] == len(values) > 0 and rows == {len(values)}
    assert names == ["exogenous.initial_state", "exogenous.noise"]
    assert np.all(values > 1.4) and set(labels.tolist()) == set(range(len(modes["modes"])))
    assert "exogenous" not in modes and modes["method"] == "mala"
    status, _, err = run(capsys, *argv, "--steps", "0", "--out", str(out))
    assert status == 2 and "steps" in err
