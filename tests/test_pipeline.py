import json
import logging
import re

import jax
import numpy as np
import pytest

from assay.cli import main
from assay.pipeline import RunConfig, run

SMALL = dict(case="toy", blocks=30, block_size=20, holdout=10, samples=64)


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("toy-run")
    summary = run(RunConfig(**SMALL), out)
    return out, summary


def test_run_writes_everything_a_user_reads(toy_run):
    out, summary = toy_run
    for name in [
        "config.toml",
        "design.json",
        "history.csv",
        "optimize.json",
        "certificate-initial.json",
        "certificate-optimized.json",
        "summary.json",
        "figures/certificate-cdf.png",
    ]:
        assert (out / name).is_file(), name
    saved = json.loads((out / "summary.json").read_text())
    for label in ("initial", "optimized"):
        assert set(saved[label]) == {"mean", "variance", "terms", "bound"}
    assert set(saved["timings"]) == {"compile", "optimize", "certify"}
    assert saved["improvement"] == pytest.approx(
        saved["initial"]["bound"] / saved["optimized"]["bound"]
    )
    assert saved["optimized"]["mean"] < saved["initial"]["mean"]
    assert summary["metric"] == "cost"
    assert saved["candidates"] == [] and saved["risk"] == "mean + 0.1*variance"


def test_config_round_trips_and_reproduces_a_run(toy_run, tmp_path):
    out, summary = toy_run
    config = RunConfig.from_toml(out)
    assert config == RunConfig(**SMALL)
    again = run(config, tmp_path)
    assert again["optimized"]["bound"] == summary["optimized"]["bound"]
    first = json.loads((out / "design.json").read_text())["flat"]
    second = json.loads((tmp_path / "design.json").read_text())["flat"]
    assert np.array_equal(first, second)


def test_rerunning_a_finished_run_resumes_from_its_files(toy_run):
    out, summary = toy_run
    again = run(RunConfig.from_toml(out), out)
    assert again["optimized"]["bound"] == summary["optimized"]["bound"]


def test_a_figures_hook_gets_only_the_case_options_it_names(tmp_path, target_problem):
    path = target_problem(
        """
        from matplotlib.figure import Figure
        from assay.cases import Case

        def figures(problem, designs, key):
            return {"designs.png": Figure()}

        CASE = Case(make, figures=figures)
        """
    )
    config = RunConfig(**{**SMALL, "case": f"{path}:make", "options": {"target": 1.0}})
    run(config, tmp_path / "run")
    assert (tmp_path / "run" / "figures" / "designs.png").is_file()
    assert RunConfig.from_toml(tmp_path / "run").options == {"target": 1.0}


def test_unknown_setting_in_a_config_is_an_error(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('case = "toy"\nsampels = 3\n')
    with pytest.raises(ValueError, match="unknown setting"):
        RunConfig.from_toml(path)


def test_cli_run_with_config_prints_the_summary(toy_run, tmp_path, capsys):
    out, _ = toy_run
    status = main(["--quiet", "run", "--config", str(out / "config.toml"), "--out", str(tmp_path)])
    printed = capsys.readouterr().out
    assert status == 0
    assert "97% bound on cost" in printed and "improvement" in printed


def test_cli_run_names_the_bound_by_the_content_and_confidence_it_was_given(tmp_path, capsys):
    config = RunConfig(**{**SMALL, "content": 0.9, "confidence": 0.95})
    (tmp_path / "run.toml").write_text(config.to_toml())
    status = main(
        ["--quiet", "run", "--config", str(tmp_path / "run.toml"), "--out", str(tmp_path)]
    )
    printed = capsys.readouterr().out
    assert status == 0
    assert "90%-content 95%-confidence bound on cost" in printed and "97%" not in printed


def test_cli_run_settings_given_beside_a_config_override_it(toy_run, tmp_path, capsys):
    out, _ = toy_run
    argv = ["--quiet", "run", "--config", str(out), "--blocks", "40", "--seed", "0"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    ran = RunConfig.from_toml(tmp_path)
    assert ran == RunConfig(**{**SMALL, "blocks": 40})
    certificate = json.loads((tmp_path / "certificate-optimized.json").read_text())
    assert len(certificate["maxima"]) == 40


def test_cli_run_without_a_config_takes_the_defaults_of_run_config(monkeypatch):
    import assay.pipeline

    class RanError(Exception):
        pass

    def run_and_stop(config, *args, **kwargs):
        raise RanError(config)

    monkeypatch.setattr(assay.pipeline, "run", run_and_stop)
    with pytest.raises(RanError) as ran:
        main(["--quiet", "run", "toy", "--samples", "64"])
    assert ran.value.args[0] == RunConfig(case="toy", samples=64)


def test_cli_run_needs_a_case_or_a_config(capsys):
    assert main(["run"]) == 2
    assert "--config" in capsys.readouterr().err


def test_optimize_command_finds_the_design_a_run_optimizes_to(toy_run, tmp_path, capsys):
    out, _ = toy_run
    argv = ["--quiet", "optimize", "toy", "--samples", str(SMALL["samples"])]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    run_design = json.loads((out / "design.json").read_text())["flat"]
    assert json.loads((tmp_path / "design.json").read_text())["flat"] == run_design


def test_cli_run_with_a_config_refuses_case_options(toy_run, capsys):
    out, _ = toy_run
    assert main(["run", "--config", str(out), "--option", "speed=2"]) == 2
    assert "[options]" in capsys.readouterr().err


def test_fit_gev_cli_json_matches_port_pirie(capsys):
    from pathlib import Path

    data = Path(__file__).parent / "data" / "portpirie.csv"
    assert main(["fit-gev", str(data), "--column", "SeaLevel", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert set(record) == {"mu", "sigma", "xi", "se_mu", "se_sigma", "se_xi", "nll", "bound"}
    assert record["mu"] == pytest.approx(3.87475, rel=1e-4)
    assert record["nll"] == pytest.approx(-4.339058, abs=1e-5)


@pytest.mark.parametrize(
    ("content", "column", "message"),
    [
        ("a\n1\n2\n", "a", "at least 10"),
        ("a\n" + "1\n" * 12, "a", "constant"),
        ("a\n" + "x\n" * 12, "a", "not numbers"),
        ("a,b\n1,2\n", "c", "no column"),
    ],
)
def test_fit_gev_cli_bad_files(tmp_path, capsys, content, column, message):
    path = tmp_path / "maxima.csv"
    path.write_text(content)
    assert main(["fit-gev", str(path), "--column", column]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_ablation_re_solves_on_one_sample_set(tmp_path):
    import jax

    from assay.cases import load_problem
    from assay.optimize import optimize
    from assay.pipeline import ablate

    config = RunConfig(case="toy", samples=64)
    rows = ablate(config, tmp_path)
    assert [(r["gradient"], r["variance_weight"]) for r in rows] == [
        ("ad", 0.1),
        ("fd", 0.1),
        ("ad", 0.0),
    ]
    direct = optimize(load_problem("toy"), key=jax.random.fold_in(jax.random.key(0), 0), samples=64)
    assert rows[0]["mean"] == direct.mean
    # FD reaches the same optimum of this smooth problem to its truncation error.
    assert rows[1]["mean"] == pytest.approx(direct.mean, rel=1e-6)
    assert json.loads((tmp_path / "ablation.json").read_text())["rows"] == rows


def test_a_configuration_with_an_unknown_precision_is_refused(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('case = "toy"\nprecision = "half"\n')
    with pytest.raises(ValueError, match='precision must be "double" or "single"'):
        RunConfig.from_toml(path)


def test_an_interrupted_ablation_keeps_its_finished_runs_and_resumes(tmp_path, monkeypatch, caplog):
    from assay.pipeline import ablate

    config = RunConfig(case="toy", samples=64)
    complete = ablate(config, tmp_path / "complete")
    assert not (tmp_path / "complete" / "checkpoints").exists()

    from assay.optimize import evaluator

    real_save = evaluator.Evaluator.save
    saves = []

    def save_then_stop_in_the_second_run(self):
        real_save(self)
        if self._checkpoint is not None and self._checkpoint.exists():
            saves.append(self._checkpoint)
        # The FD run (the second) stops after its first checkpoint, mid-optimization.
        if len(set(saves)) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(evaluator.Evaluator, "save", save_then_stop_in_the_second_run)
    with pytest.raises(KeyboardInterrupt):
        ablate(config, tmp_path / "stopped")
    assert saves[-1].parent == tmp_path / "stopped" / "checkpoints" and saves[-1].exists()
    kept = json.loads((tmp_path / "stopped" / "ablation.json").read_text())["rows"]
    assert [row["run"] for row in kept] == [complete[0]["run"]]

    monkeypatch.setattr(evaluator.Evaluator, "save", real_save)
    with caplog.at_level(logging.INFO, logger="assay"):
        resumed = ablate(config, tmp_path / "stopped")
    assert "1 of 3 runs resumed" in caplog.text
    assert f"resuming from {saves[-1]}" in caplog.text
    strip = [{k: v for k, v in row.items() if k != "wall_time"} for row in complete]
    assert [{k: v for k, v in row.items() if k != "wall_time"} for row in resumed] == strip
    assert resumed[0] == kept[0]
    assert not (tmp_path / "stopped" / "checkpoints").exists()


def test_an_ablation_of_another_configuration_is_refused(tmp_path):
    from assay.pipeline import ablate

    first = ablate(RunConfig(case="toy", samples=64), tmp_path)
    saved = (tmp_path / "ablation.json").read_text()
    with pytest.raises(ValueError, match=r"samples 64, not 32\); delete it or choose another"):
        ablate(RunConfig(case="toy", samples=32), tmp_path)
    assert (tmp_path / "ablation.json").read_text() == saved
    assert ablate(RunConfig(case="toy", samples=64), tmp_path) == first


def test_a_directory_of_another_run_is_refused_before_any_work(tmp_path, no_optimization):
    from assay.pipeline import run

    stored = RunConfig(case="toy", seed=0, options={"gain": 2.0}).to_toml()
    (tmp_path / "config.toml").write_text(stored)
    with pytest.raises(
        ValueError, match=re.escape("seed 0, not 1; options {'gain': 2.0}, not {})")
    ):
        run(RunConfig(case="toy", seed=1), tmp_path)
    assert (tmp_path / "config.toml").read_text() == stored
    assert sorted(path.name for path in tmp_path.iterdir()) == ["config.toml"]


# --- streams: the command line certifies on the streams of a run --------------------------------


class StoppedError(Exception):
    pass


def test_cli_certify_and_sensitivity_use_the_streams_of_a_run(
    toy_run, tmp_path, target_problem, monkeypatch
):
    import importlib

    import assay.pipeline
    from assay import _keys
    from assay.certify.certificate import Certificate

    def data(key):
        return np.asarray(jax.random.key_data(key)).tolist()

    # The keys `run` gives each certificate (certification stubbed: a saved certificate of
    # the toy run stands in, and the run stops at its sensitivity study).
    seen = {}
    saved = Certificate.load(toy_run[0] / "certificate-initial.json")

    def recorder(kind, result):
        def record(problem, design, **kwargs):
            seen.setdefault(kind, []).append((data(kwargs["key"]), data(kwargs["fit_key"])))
            if result is None:
                raise StoppedError
            return result

        return record

    monkeypatch.setattr(assay.pipeline, "certify", recorder("certify", saved))
    monkeypatch.setattr(assay.pipeline, "sensitivity", recorder("sensitivity", None))
    path = target_problem(
        """
        from assay.cases import Case, SensitivityStudy

        CASE = Case(make, sensitivity=SensitivityStudy(vary=["target"]))
        """
    )
    spec = f"{path}:make"
    with pytest.raises(StoppedError):
        run(RunConfig(case=spec, samples=8, max_iterations=3, seed=5), tmp_path / "run")
    # ...and the keys `assay certify` and `assay sensitivity` give theirs for the same seed.
    certificate = importlib.import_module("assay.certify.certificate")
    monkeypatch.setattr(certificate, "certify", recorder("cli certify", None))
    monkeypatch.setattr(certificate, "sensitivity", recorder("cli sensitivity", None))
    for command in ("certify", "sensitivity"):
        with pytest.raises(StoppedError):
            main(["--quiet", command, spec, "--seed", "5", "--out", str(tmp_path / "cli")])
    fit = data(_keys.fit_key(5))
    assert seen["certify"] == [(data(_keys.certification_key(5)), fit)] * 2
    assert seen["sensitivity"] == [(data(_keys.sensitivity_key(5)), fit)]
    assert seen["cli certify"] == seen["certify"][:1]
    assert seen["cli sensitivity"] == seen["sensitivity"]


def test_cli_certify_of_a_run_design_reproduces_its_certificate(toy_run, tmp_path):
    out, _ = toy_run
    sizes = ["--blocks", str(SMALL["blocks"]), "--block-size", str(SMALL["block_size"])]
    sizes += ["--holdout", str(SMALL["holdout"]), "--seed", "0"]
    design = ["--design", str(out / "design.json")]
    assert main(["--quiet", "certify", "toy", *design, *sizes, "--out", str(tmp_path)]) == 0
    ran = json.loads((out / "certificate-optimized.json").read_text())
    cli = json.loads((tmp_path / "certificate-worst-case.json").read_text())
    for field in ("key_data", "fit_key_data"):
        assert cli["provenance"][field] == ran["provenance"][field], field
    assert cli["maxima"] == ran["maxima"] and cli["bound"] == ran["bound"]


# --- settings are checked before any work -------------------------------------------------------


@pytest.fixture
def no_optimization(monkeypatch):
    import assay.pipeline

    def refuse(*args, **kwargs):
        raise AssertionError("the optimization started before the settings were checked")

    monkeypatch.setattr(assay.pipeline, "optimize", refuse)


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        (dict(blocks=-5), "blocks must be an integer >= 10 (a GEV fit needs at least 10 block"),
        (dict(block_size=0), "block_size must be an integer >= 1"),
        (dict(holdout=4), "holdout must be 0 (no soundness tests) or an integer >= 5, got 4"),
        (dict(samples=1), "samples must be enough runs for the risk mean + 0.1*variance, got 1"),
        (dict(samples=50, risk="mean + cvar(0.99)"), "samples must be enough runs for the risk"),
        (dict(risk="mean + cvar(0.9", samples=512), "risk must be a risk of the cost"),
        (dict(risk="mean", variance_weight=0.1), "risk must be left out where variance_weight"),
        (dict(content=0.0), "content must be a number in (0, 1), e.g. 0.97, got 0.0"),
        (dict(confidence=True), "confidence must be a number in (0, 1)"),
        (dict(method="BFGS"), "method must be one of ['L-BFGS-B', 'SLSQP', 'trust-constr'"),
        (dict(fit="laplace"), 'fit must be "mle" (maximum likelihood) or "bayes" (NUTS)'),
        (dict(seed=2**63), "seed must be an integer in [0, 2**63)"),
        (dict(options={"target": [1.0]}), "options must be a table of the case's factory"),
        (dict(case=""), "case must be a built-in case name or path/to/file.py:factory"),
        (dict(falsify=float("inf")), "falsify must be a finite threshold of the certified"),
        (dict(challenge="yes"), "challenge must be true or false"),
    ],
)
def test_a_run_config_refuses_a_bad_value_naming_it(settings, message):
    from assay.pipeline import SettingError

    with pytest.raises(SettingError) as refused:
        RunConfig(**{**SMALL, **settings})
    assert message in str(refused.value)
    assert refused.value.setting == next(iter(settings))


def test_samples_of_one_are_fine_without_a_variance_weight():
    RunConfig(**{**SMALL, "samples": 1, "variance_weight": 0.0})


@pytest.mark.parametrize("job", ["run", "ablate"])
def test_a_run_refused_at_validation_leaves_no_files(tmp_path, no_optimization, job):
    import assay.pipeline
    from assay.pipeline import SettingError

    out = tmp_path / "deep" / "run"
    with pytest.raises(SettingError, match=r"metric must be a metric of toy: \['cost', 'peak'\]"):
        getattr(assay.pipeline, job)(RunConfig(**{**SMALL, "metric": "speed"}), out)
    with pytest.raises(ValueError, match="does not take the option"):
        getattr(assay.pipeline, job)(RunConfig(**{**SMALL, "options": {"speed": 2}}), out)
    assert list(tmp_path.iterdir()) == []


def test_a_method_that_cannot_honour_constraints_is_refused_at_validation(
    tmp_path, target_problem, no_optimization
):
    from assay.pipeline import SettingError

    path = target_problem(
        """
        import dataclasses

        def make_constrained():
            return dataclasses.replace(make(), constraints=lambda theta: theta)
        """
    )
    config = RunConfig(**{**SMALL, "case": f"{path}:make_constrained"})
    with pytest.raises(SettingError, match=r"method must be one of \['SLSQP', 'trust-constr'\]"):
        run(config, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_check_output_says_why_a_path_cannot_be_written(tmp_path):
    from assay.pipeline import SettingError, check_output

    blocker = tmp_path / "file"
    blocker.write_text("")
    assert check_output(tmp_path / "new" / "folder") == tmp_path / "new" / "folder"
    assert check_output(tmp_path / "new" / "store.json", kind="file").name == "store.json"
    for path, kind, reason in [
        (blocker, "folder", "(it is a file)"),
        (blocker / "run", "folder", f"({blocker} is a file)"),
        (tmp_path, "file", "(it is a folder)"),
        (blocker / "store.json", "file", f"({blocker} is a file)"),
    ]:
        with pytest.raises(SettingError) as refused:
            check_output(path, kind=kind)
        assert refused.value.setting == "out" and str(refused.value).endswith(reason)
    assert not (tmp_path / "new").exists()


def test_a_setting_error_survives_pickling():
    import pickle

    from assay.pipeline import SettingError

    error = pickle.loads(pickle.dumps(SettingError("blocks", 3, "an integer >= 10", "why")))
    assert (error.setting, error.given, str(error)) == (
        "blocks",
        3,
        "blocks must be an integer >= 10, got 3 (why)",
    )


def test_a_run_minimizes_the_risk_it_is_given_and_reports_each_term(tmp_path):
    risk = "mean + 0.1*variance + cvar(0.9, peak)"
    config = RunConfig(**SMALL, risk=risk)
    summary = run(config, tmp_path)
    assert summary["risk"] == risk
    for label in ("initial", "optimized"):
        assert list(summary[label]["terms"]) == ["mean", "variance", "cvar(0.9, peak)"]
        assert set(summary["held_out"][label]) == {"objective", *summary[label]["terms"]}
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["optimized"]["terms"] == summary["optimized"]["terms"]
    text = (tmp_path / "config.toml").read_text()
    assert '[risk]\nmean = 1.0\nvariance = 0.1\n"cvar(0.9, peak)" = 1.0\n' in text
    assert RunConfig.from_toml(tmp_path) == config
    assert (tmp_path / "history.csv").read_text().splitlines()[0].endswith('"cvar(0.9, peak)"')
    record = json.loads((tmp_path / "optimize.json").read_text())
    assert record["risk"] == risk and record["settings"]["risk"] == risk
    page = (tmp_path / "report.html").read_text()
    assert "cvar(0.9, peak)" in page and "held out" in page


def test_a_risk_table_in_a_run_toml(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('case = "toy"\n[risk]\nmean = 1\n"cvar(0.95)" = 2.0\n')
    assert RunConfig.from_toml(path).risk == "mean + 2*cvar(0.95)"
    path.write_text('case = "toy"\n[risk]\nmean = 1\n"cvar(1.5)" = 2.0\n')
    with pytest.raises(ValueError, match=r"run\.toml: \[risk\] 'cvar\(1\.5\)'"):
        RunConfig.from_toml(path)
    path.write_text('case = "toy"\nrisk = "mean + cvar(0.9, speed)"\n')
    with pytest.raises(ValueError, match="reads the metric 'speed'"):
        RunConfig.from_toml(path).validate()


def test_cli_risk_replaces_the_variance_weight_of_a_config(toy_run, tmp_path, capsys):
    out, _ = toy_run
    argv = ["--quiet", "ablate", "--config", str(out), "--risk", "mean + cvar(0.9)"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "ablation.json").read_text())["rows"]
    assert [row["risk"] for row in rows] == ["mean + cvar(0.9)"] * 2 + ["mean + 0*variance"]
    assert main(["run", "--config", str(out), "--risk", "mean +", "--out", str(tmp_path)]) == 2
    assert "column 7" in capsys.readouterr().err
    both = ["run", "toy", "--risk", "mean", "--variance-weight", "0.2", "--out", str(tmp_path)]
    assert main(both) == 2
    assert "give one of the two" in capsys.readouterr().err
