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
        (["optimize", "toy", "--samples", "1"], "samples >= 2"),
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
    argv += ["--blocks", "30", "--block-size", "50", "--out", str(out)]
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
    assert "gev0" in stdout and "normal" in stdout

    studied.clear()
    status, _, _ = run(capsys, *argv[:-2], "--seed", "1", "--out", str(out))
    assert status == 0 and studied == ["gev0", "normal"]
