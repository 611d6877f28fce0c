import json
import logging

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
        assert set(saved[label]) == {"mean", "variance", "bound"}
    assert set(saved["timings"]) == {"compile", "optimize", "certify"}
    assert saved["improvement"] == pytest.approx(
        saved["initial"]["bound"] / saved["optimized"]["bound"]
    )
    assert saved["optimized"]["mean"] < saved["initial"]["mean"]
    assert summary["metric"] == "cost"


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

        def figures(problem, designs, key):
            return {"designs.png": Figure()}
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


def test_an_ablation_of_another_configuration_starts_afresh(tmp_path):
    from assay.pipeline import ablate

    first = ablate(RunConfig(case="toy", samples=64), tmp_path)
    second = ablate(RunConfig(case="toy", samples=32), tmp_path)
    assert first[0]["mean"] != second[0]["mean"]
