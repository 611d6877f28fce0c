"""What `assay run` adds about failures: the challenge of the optimized end point (on by
default) and, with `--falsify T`, the study of how the optimized design fails."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from assay import challenge, failure_probability
from assay._keys import challenge_key, failure_key
from assay.cases import load_problem
from assay.certify.certificate import Certificate
from assay.cli import main
from assay.pipeline import RunConfig, run
from assay.report.html import render_report
from assay.run_failure import write_failure
from assay.runs import load_design

SMALL = dict(blocks=30, block_size=20, holdout=10, samples=64)

BOUNDED_CASE = """
import jax.numpy as jnp
import numpyro.distributions as dist

import assay


def make():
    # The cost is u ~ U(0, 1) at the optimum theta = 1: its end point is 1.
    return assay.DesignProblem(
        jnp.array([0.0]),
        exogenous={"u": dist.Uniform(0.0, 1.0)},
        simulate=lambda theta, phi: (theta[0] - 1.0) ** 2 + phi["u"],
        cost=lambda x: x,
        lower=jnp.array([-2.0]),
        upper=jnp.array([2.0]),
    )
"""


def _case(tmp_path: Path, name: str, source: str) -> str:
    path = tmp_path / f"{name}.py"
    path.write_text(source)
    return f"{path}:make"


def test_a_run_challenges_the_optimized_end_point_and_states_the_same_bound(tmp_path, monkeypatch):
    case = _case(tmp_path, "bounded", BOUNDED_CASE)
    summary = run(RunConfig(case=case, **SMALL), tmp_path / "on")
    optimized = Certificate.load(tmp_path / "on" / "certificate-optimized.json")
    assert optimized.credibly_bounded and optimized.endpoint_bound is not None
    found = optimized.challenge
    assert found is not None and found.threshold == optimized.endpoint_bound
    assert found.method == "mala" and found.simulations > 0
    # The stated end point covers the true one, 1, so no run is above it.
    assert optimized.endpoint_bound >= 1.0 and not found.refuted and found.found == 0
    record = {k: v for k, v in found.to_dict().items() if k != "worst_draw"}
    assert json.dumps(summary["challenge"]) == json.dumps(record)  # NaN: no run was worst
    # It is `assay.challenge` on the run's design with the run's challenge key.
    problem = load_problem(case)
    design = load_design(tmp_path / "on" / "design.json", problem)
    unchallenged = dataclasses.replace(optimized, challenge=None)
    again = challenge(problem, design, unchallenged, key=challenge_key(0)).challenge
    assert json.dumps(again.to_dict()) == json.dumps(found.to_dict())
    # Only the optimized design's certificate, the run's claim, is challenged.
    assert Certificate.load(tmp_path / "on" / "certificate-initial.json").challenge is None
    assert "end point challenged" in render_report(tmp_path / "on")

    # Run again in the same directory (a resumed run): the saved challenge is kept, not searched.
    def no_search(*args, **kwargs):
        raise AssertionError("the end point was searched again")

    monkeypatch.setattr("assay.pipeline.challenge", no_search)
    again_summary = run(RunConfig(case=case, **SMALL), tmp_path / "on")
    kept = Certificate.load(tmp_path / "on" / "certificate-optimized.json").challenge
    assert json.dumps(kept.to_dict()) == json.dumps(found.to_dict())
    assert json.dumps(again_summary["challenge"]) == json.dumps(summary["challenge"])
    assert "challenge" not in again_summary["timings"]  # no search ran this time
    monkeypatch.undo()

    off = run(RunConfig(case=case, challenge=False, **SMALL), tmp_path / "off")
    unchallenged = Certificate.load(tmp_path / "off" / "certificate-optimized.json")
    assert unchallenged.challenge is None and off["challenge"] is None
    assert off["optimized"]["bound"] == summary["optimized"]["bound"]
    assert unchallenged.endpoint_bound == optimized.endpoint_bound


def test_run_falsify_says_how_the_optimized_design_fails(
    tmp_path, capsys, monkeypatch, toy_with_runs
):
    case = toy_with_runs
    out = tmp_path / "run"
    sizes = [f"--{name.replace('_', '-')}={value}" for name, value in SMALL.items()]
    code = main(["run", case, *sizes, "--falsify", "0.3", "--no-challenge", "--out", str(out)])
    assert code == 0
    assert RunConfig.from_toml(out) == RunConfig(case=case, falsify=0.3, challenge=False, **SMALL)
    record = json.loads((out / "failure.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    problem = load_problem(case)
    design = load_design(out / "design.json", problem)
    # `assay failure-probability --seed 0 --simulations 100000` gives the run's rate again.
    rate = failure_probability(
        problem, design, key=failure_key(0), metric="cost", threshold=0.3, simulations=100_000
    )
    assert record["probability"] == json.loads(json.dumps(rate.to_dict()))
    assert rate.failures > 0 and rate.lower < rate.estimate < rate.upper
    assert summary["failure"] == {
        "threshold": 0.3,
        "estimate": rate.estimate,
        "lower": rate.lower,
        "upper": rate.upper,
        "modes": len(record["search"]["modes"]),
    }
    assert "failure" in summary["timings"]
    search = record["search"]
    assert search["method"] == "mala" and search["failures"] > 0 and search["modes"]
    with np.load(out / "failure" / "failing_draws.npz") as draws:
        assert draws["exogenous.noise"].shape == (search["failures"], 20)
        assert np.all(draws["values"] > 0.3)
    # The modes are failure/failure_modes.json's, whose representative draws stay there only.
    saved = json.loads((out / "failure" / "failure_modes.json").read_text())["modes"]
    assert search["modes"] == [
        {k: v for k, v in mode.items() if k != "representative"} for mode in saved
    ]
    drawn = min(4, len(search["modes"]))
    assert record["mode_figures"] == [f"failure/mode-{k}.png" for k in range(1, drawn + 1)]
    for name in [*record["mode_figures"], record["draws_figure"]]:
        assert (out / name).read_bytes()[:4] == b"\x89PNG", name
    printed = capsys.readouterr().out
    assert f"failure rate (cost > 0.3): {rate.estimate:.3g}, 95% interval" in printed
    text = (out / "report.html").read_text()
    section = text[
        text.index('<section id="failure">') : text.index(
            "</section>", text.index('<section id="failure">')
        )
    ]
    assert "<h2>How it fails</h2>" in section
    assert f"{rate.failures} failures in 100,000 runs" in section
    assert section.count("<img ") == drawn + 1

    # The same command again reads the finished study back instead of searching again.
    def no_study(*args, **kwargs):
        raise AssertionError("the failure study ran again")

    monkeypatch.setattr("assay.run_failure.falsify", no_study)
    monkeypatch.setattr("assay.run_failure.failure_probability", no_study)
    code = main(["run", case, *sizes, "--falsify", "0.3", "--no-challenge", "--out", str(out)])
    assert code == 0
    assert json.loads((out / "failure.json").read_text()) == record
    assert json.loads((out / "summary.json").read_text())["failure"] == summary["failure"]
    # A study of another question about the same design is made afresh.
    monkeypatch.undo()
    other = write_failure(RunConfig(case=case, falsify=0.35, **SMALL), problem, design, out)
    assert other["threshold"] == 0.35 and other["study"]["threshold"] == 0.35


def test_a_run_directory_written_before_a_setting_existed_still_resumes():
    config = RunConfig(case="toy")
    text = config.to_toml()
    before = "".join(line for line in text.splitlines(True) if not line.startswith("challenge"))
    assert before != text
    config.check_matches(before, Path("run/config.toml"), "a run")
    with pytest.raises(ValueError, match=r"\(challenge False, not True\)"):
        config.check_matches(
            RunConfig(case="toy", challenge=False).to_toml(), Path("run/config.toml"), "a run"
        )


# The bounded case, its one name drawn by a joint sampler.
JOINT_CASE = "import jax\n" + BOUNDED_CASE.replace(
    "upper=jnp.array([2.0]),",
    'upper=jnp.array([2.0]),\n        sampler=lambda key, n: {"u": jax.random.uniform(key, (n,))},',
)


def test_a_problem_drawn_jointly_is_not_searched_and_says_why(tmp_path, caplog):
    from assay.pipeline import SettingError

    case = _case(tmp_path, "joint", JOINT_CASE)
    with pytest.raises(SettingError, match="draws its exogenous names jointly"):
        RunConfig(case=case, falsify=1.0, **SMALL).validate(tmp_path / "refused")
    assert not (tmp_path / "refused").exists()
    with caplog.at_level("WARNING", logger="assay.pipeline"):
        summary = run(RunConfig(case=case, **SMALL), tmp_path / "run")
    optimized = Certificate.load(tmp_path / "run" / "certificate-optimized.json")
    assert optimized.credibly_bounded and optimized.challenge is None
    assert summary["challenge"] is None
    assert "end point is not challenged" in caplog.text and "jointly" in caplog.text
