"""Choosing the optimized design among several optima by their certificates (`--candidates`)."""

import importlib
import json
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

import assay
from assay.candidates import distinct_optima, lowest_bound, screen_candidates, winning_result
from assay.certify.certificate import Certificate
from assay.cli import main
from assay.pipeline import RunConfig, SettingError, run

SMALL = dict(blocks=30, block_size=20, holdout=10, samples=64)

# Two wells at x = -1 and x = 1. The tilt -0.1 x makes x = 1 lower in objective by about 0.2,
# but the noise 0.1 (1.5 + x) a is five times larger there (0.25 against 0.05): the 97% bound
# on the cost of 20 runs is about -0.1 + 0.25 * 2.8 = 0.6 at x = 1 against 0.1 + 0.05 * 2.8 =
# 0.24 at x = -1, a gap far above what 30 blocks can blur.
TWO_WELLS = textwrap.dedent(
    """
    import jax.numpy as jnp
    import numpyro.distributions as dist
    import assay

    def make():
        return assay.DesignProblem(
            jnp.array([0.9]),
            exogenous={"a": dist.Normal(0.0, 1.0)},
            simulate=lambda theta, phi: {"x": theta[0], "a": phi["a"]},
            cost=lambda t: (t["x"] ** 2 - 1) ** 2 - 0.1 * t["x"] + 0.1 * (1.5 + t["x"]) * t["a"],
            lower=jnp.array([-2.0]),
            upper=jnp.array([2.0]),
        )
    """
)


@pytest.fixture(scope="module")
def two_wells(tmp_path_factory):
    folder = tmp_path_factory.mktemp("two-wells")
    path = folder / "two_wells.py"
    path.write_text(TWO_WELLS)
    config = RunConfig(case=f"{path}:make", starts=4, candidates=2, **SMALL)
    out = folder / "run"
    summary = run(config, out)
    return config, out, summary


def test_a_run_screens_the_best_distinct_optima_and_keeps_the_lowest_bound(two_wells):
    _, out, summary = two_wells
    candidates = summary["candidates"]
    assert len(candidates) == 2
    wells = sorted(round(candidate["design"][0]) for candidate in candidates)
    assert wells == [-1, 1]  # distinct optima, not two starts of one well
    for candidate in candidates:
        k = candidate["start"]
        certificate = Certificate.load(out / f"certificate-candidate-{k}.json")
        assert (out / f"maxima-candidate-{k}.npz").is_file()
        assert (certificate.blocks, certificate.block_size, certificate.holdout) == (30, 20, 0)
        assert candidate["bound"] == certificate.bound
    # Best objective first; the winner is the lowest screened bound, here the quieter well.
    assert candidates[0]["objective"] < candidates[1]["objective"]
    winners = [candidate for candidate in candidates if candidate["winner"]]
    assert len(winners) == 1
    winner = winners[0]
    assert winner["bound"] == min(candidate["bound"] for candidate in candidates)
    assert winner is candidates[1] and round(winner["design"][0]) == -1


def test_the_run_describes_and_certifies_the_winner(two_wells):
    _, out, summary = two_wells
    winner = next(candidate for candidate in summary["candidates"] if candidate["winner"])
    record = json.loads((out / "design.json").read_text())
    assert list(record["entries"].values()) == winner["design"]
    optimized = Certificate.load(out / "certificate-optimized.json")
    assert optimized.provenance["design_hash"] == record["sha256"]
    assert (optimized.blocks, optimized.holdout) == (30, 10)
    # The full certificate draws apart from the screen that chose the winner.
    screen = Certificate.load(out / f"certificate-candidate-{winner['start']}.json")
    assert not np.array_equal(optimized.maxima, screen.maxima)
    optimization = json.loads((out / "optimize.json").read_text())
    assert optimization["optimized"]["objective"] == winner["objective"]
    assert summary["optimized"]["mean"] == winner["mean"]
    assert len(optimization["starts"]) == 4
    assert f"start {winner['start']} of 4 has the lowest screened bound" in optimization["message"]


def test_the_report_lists_the_candidates_apart_from_the_certificates(two_wells):
    _, out, summary = two_wells
    page = (out / "report.html").read_text()
    section = page.split('<section id="candidates">')[1].split("</section>")[0]
    assert section.count("<tr>") == 1 + len(summary["candidates"])  # the header, a row each
    assert "<b>winner</b>" in section and "theta[0] = " in section
    assert 'id="certificate-candidate-' not in page
    assert 'id="certificate-optimized"' in page


def test_a_rerun_from_the_command_line_resumes_without_simulating(two_wells, monkeypatch, capsys):
    _, out, summary = two_wells
    stores = {path.name: path.stat().st_mtime_ns for path in out.glob("maxima-*.npz")}

    def simulate(*args, **kwargs):
        raise AssertionError("a finished run simulated blocks again")

    # `assay.certify.certify`, the function, hides the module's name as an attribute.
    monkeypatch.setattr(
        importlib.import_module("assay.certify.sampling"), "compute_blocks", simulate
    )
    code = main(["run", "--config", str(out), "--candidates", "2", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0
    assert "screened bound (30 blocks of 20)" in printed and "winner" in printed
    again = json.loads((out / "summary.json").read_text())
    assert again["candidates"] == summary["candidates"]
    assert {path.name: path.stat().st_mtime_ns for path in out.glob("maxima-*.npz")} == stores


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"starts": 2, "candidates": 3}, r"candidates must be at most starts = 2, got 3 \("),
        ({"candidates": 0}, "candidates must be an integer >= 1"),
        ({"starts": 2, "candidates": True}, "candidates must be an integer >= 1"),
        ({"starts": 2, "candidates": 1.5}, "candidates must be an integer >= 1"),
    ],
)
def test_bad_candidates_are_refused_when_the_configuration_is_made(settings, message):
    with pytest.raises(SettingError, match=message):
        RunConfig(case="toy", **settings)


def test_the_command_line_refuses_more_candidates_than_starts_before_any_work(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["run", "toy", "--starts", "2", "--candidates", "3", "--out", str(out)])
    error = capsys.readouterr().err
    assert code == 2
    assert "--candidates must be at most starts = 2, got 3" in error and "--starts" in error
    assert not out.exists()


def test_a_run_toml_with_more_candidates_than_starts_names_the_file(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('case = "toy"\nstarts = 2\ncandidates = 4\n')
    with pytest.raises(ValueError, match=r"run\.toml: candidates must be at most starts = 2"):
        RunConfig.from_toml(path)


def test_distinct_optima_scale_unbounded_entries_by_their_size():
    # Unbounded: the scale is max(1, |a|, |b|), so 1000 and 1000.5 are the same at 1e-3 and
    # 0.1 and 0.1005 are not (scale 1).
    infinite = np.array([np.inf])
    designs = [np.array([1000.0]), np.array([1000.5]), np.array([0.1]), np.array([0.1005])]
    kept = distinct_optima(designs, [1.0, 2.0, 3.0, 4.0], 4, -infinite, infinite)
    assert kept == [0, 2]
    assert distinct_optima(designs, [1.0, 2.0, 3.0, 4.0], 4, -infinite, infinite, 0.0) == [
        0,
        1,
        2,
        3,
    ]
    assert distinct_optima(designs, [4.0, 3.0, 2.0, 1.0], 1, -infinite, infinite) == [3]


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (([np.zeros(1)], [0.0], 0), "count must be an integer >= 1, got 0"),
        (([np.zeros(1)], [0.0, 1.0], 1), "give one objective per design"),
        (([np.zeros(2)], [0.0], 1), "every design must have the bounds' 1 entries"),
    ],
)
def test_distinct_optima_refuses_bad_arguments(arguments, message):
    with pytest.raises(ValueError, match=message):
        distinct_optima(*arguments, np.zeros(1), np.ones(1))


def test_lowest_bound_ranks_a_missing_bound_last():
    assert lowest_bound([None, float("nan"), 2.0]) == 2
    assert lowest_bound([None, None]) == 0
    with pytest.raises(ValueError, match="no bounds"):
        lowest_bound([])


def test_a_single_start_has_nothing_to_choose_among(tmp_path):
    problem = assay.DesignProblem(
        jnp.array([0.5]),
        exogenous={"a": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: theta[0] + 0.1 * phi["a"],
        cost=lambda x: x**2,
    )
    result = assay.optimize(problem, key=jax.random.key(0), samples=8)
    with pytest.raises(ValueError, match="single start"):
        screen_candidates(problem, result, 2, key=jax.random.key(1), folder=tmp_path)
    with pytest.raises(ValueError, match="single start"):
        winning_result(result, 0, held_out=None)
    assert not any(tmp_path.iterdir())
