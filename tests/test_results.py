"""`make results`: the markers, the stamps that let finished runs be reused, and the renderers."""

import doctest
import json
import shutil
from pathlib import Path

import pytest
from benchmarks import results
from benchmarks.results import (
    RESULTS,
    STAMP,
    Command,
    ResultsError,
    Table,
    find_regions,
    main,
    replace_regions,
    scan,
)

from assay._io import atomic_write_json

ROOT = Path(__file__).resolve().parents[1]
CODE = {"commit": "0123456789abcdef0123456789abcdef01234567", "changes": None}
TOY = Table(
    "toy-ablation",
    ("README.md",),
    (
        Command(
            "ablation",
            ("ablate", "toy", "--samples", "16", "--max-iterations", "3", "--out", "{out}"),
            ("ablation.json",),
        ),
    ),
    results.ablation_renderer("mean cost", "{:.3f}".format, details=True),
)
README = (
    "# A title  \n"
    "\n"
    "Text before, with trailing spaces   \n"
    "```\n"
    "<!-- results: not-a-table -->\n"
    "```\n"
    "<!-- results: toy-ablation -->\n"
    "| a hand-typed table |\n"
    "<!-- /results: toy-ablation -->\n"
    "\n"
    "Text after, and no newline at the end"
)


def _surroundings(text: str) -> tuple[str, str]:
    start = text.index("<!-- results: toy-ablation -->")
    end = text.index("<!-- /results: toy-ablation -->")
    return text[:start], text[end:]


def test_the_examples_in_the_module_hold(tmp_path):
    failures, tried = doctest.testmod(results, extraglobs={"tmp_path": tmp_path})
    assert tried > 5
    assert failures == 0


def test_replacing_a_region_leaves_everything_else_byte_for_byte():
    new = replace_regions(README, "README.md", {"toy-ablation": "| new |\n\nProduced by x."})
    assert _surroundings(new) == _surroundings(README)
    assert "| new |\n\nProduced by x.\n<!-- /results" in new
    assert "hand-typed" not in new
    assert replace_regions(new, "README.md", {"toy-ablation": "| new |\n\nProduced by x."}) == new


def test_windows_line_endings_stay_windows_line_endings():
    text = "a\r\n<!-- results: t -->\r\nold\r\n<!-- /results: t -->\r\nb\r\n"
    assert replace_regions(text, "F.md", {"t": "x\ny"}) == (
        "a\r\n<!-- results: t -->\r\nx\r\ny\r\n<!-- /results: t -->\r\nb\r\n"
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("a\n<!-- results: t -->\n| x |\n", r"F\.md:2: .*is never closed"),
        ("a\n\n<!-- /results: t -->\n", r"F\.md:3: .*closes a table that no"),
        ("<!-- results: t -->\n<!-- results: u -->\n", r"F\.md:2: .*opens a table inside `t`"),
        ("<!-- results: t -->\n<!-- /results: u -->\n", r"F\.md:2: .*`t` is open since line 1"),
    ],
)
def test_a_marker_without_its_partner_names_the_file_and_line(text, message):
    with pytest.raises(ResultsError, match=message):
        find_regions(text, "F.md")


def test_markers_in_a_code_fence_are_text():
    assert [region.name for region in find_regions(README, "README.md")] == ["toy-ablation"]


def _root(tmp_path: Path, readme: str = README, soundness: str | None = None) -> Path:
    (tmp_path / "README.md").write_text(readme, encoding="utf-8")
    if soundness is not None:
        (tmp_path / "docs").mkdir()
        (tmp_path / "docs" / "soundness.md").write_text(soundness, encoding="utf-8")
    return tmp_path


def test_an_unknown_table_a_missing_marker_and_a_wrong_file_are_errors(tmp_path):
    root = _root(tmp_path, README.replace("toy-ablation", "toy-ablatoin"))
    with pytest.raises(ResultsError, match=r"README\.md:7: no results table is called"):
        scan(root, [TOY])
    root = _root(tmp_path, "no markers here\n")
    with pytest.raises(ResultsError, match=r"README\.md:1: table 'toy-ablation' is registered"):
        scan(root, [TOY])
    root = _root(tmp_path, "no markers here\n", soundness=README)
    with pytest.raises(ResultsError, match=r"docs/soundness\.md:7: .*not docs/soundness\.md"):
        scan(root, [TOY])
    assert main(["--check"], root=root, tables=[TOY]) == 2


def test_every_registered_table_has_its_markers_in_the_docs():
    found = scan(ROOT, results.TABLES)
    assert all(found[table.name] for table in results.TABLES)


def test_a_table_shown_in_several_files_is_the_same_in_each():
    # `make results` writes one rendering into every file of a table; a hand edit of one copy
    # would make the README and docs/ disagree until the next run.
    found = scan(ROOT, results.TABLES)
    several = [table for table in results.TABLES if len(table.files) > 1]
    assert several, "no table is shown in several files: this test checks nothing"
    for table in several:
        texts = {
            region.path: results.region_text((ROOT / region.path).read_text("utf-8"), region)
            for region in found[table.name]
        }
        assert len(set(texts.values())) == 1, f"{table.name} differs between {sorted(texts)}"


@pytest.fixture(scope="module")
def _toy_made(tmp_path_factory):
    """A repository with a README holding the toy table, after one real `make results`."""
    root = _root(tmp_path_factory.mktemp("toy"))
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(results, "code_identity", lambda: dict(CODE))
        assert main([], root=root, tables=[TOY]) == 0
    return root


@pytest.fixture
def toy_root(_toy_made, tmp_path, monkeypatch):
    """A copy of that repository, for a test to change."""
    monkeypatch.setattr(results, "code_identity", lambda: dict(CODE))
    root = tmp_path / "repository"
    shutil.copytree(_toy_made, root)
    return root


def _never(args, cwd):
    raise AssertionError(f"ran assay {args}, which should have been reused")


def test_a_real_toy_run_renders_into_the_readme(toy_root, capsys):
    text = (toy_root / "README.md").read_text(encoding="utf-8")
    assert _surroundings(text) == _surroundings(README)
    out = toy_root / RESULTS / "toy-ablation" / "ablation"
    rows = json.loads((out / "ablation.json").read_text())["rows"]
    assert [row["run"] for row in rows] == ["AD, λ = 0.1", "FD, λ = 0.1", "AD, λ = 0"]
    for row in rows:
        line = (
            f"| {row['run']} | {row['mean']:.3f} | {row['variance']:.3f} | "
            f"{results.duration(row['wall_time'])} | {row['evaluations']} "
            f"({row['iterations']} iterations, {row['status']}) |"
        )
        assert line in text
    stamp = json.loads((out / STAMP).read_text())
    assert stamp["command"] == TOY.commands[0].argv(TOY.name)
    assert stamp["commit"] == CODE["commit"] and stamp["resumed"] is False
    assert stamp["seconds"] > 0
    footer = (
        "Produced by `assay ablate toy --samples 16 --max-iterations 3 --out "
        "runs/results/toy-ablation/ablation` (`make results`) on "
        f"{results.machine()}, {stamp['finished'][:10]}, commit 0123456.\n"
        "<!-- /results: toy-ablation -->"
    )
    assert footer in text


def test_a_finished_run_of_the_same_commit_is_reused_and_the_result_is_the_same(toy_root):
    before = (toy_root / "README.md").read_bytes()
    assert main([], root=toy_root, tables=[TOY], execute=_never) == 0
    assert (toy_root / "README.md").read_bytes() == before


def test_check_passes_when_the_docs_agree_and_fails_when_a_number_changed(toy_root, capsys):
    assert main(["--check"], root=toy_root, tables=[TOY], execute=_never) == 0
    readme = toy_root / "README.md"
    text = readme.read_text(encoding="utf-8")
    edited = text.replace("| AD, λ = 0.1 | ", "| AD, λ = 0.1 | 9", 1)
    readme.write_text(edited, encoding="utf-8")
    capsys.readouterr()
    assert main(["--check"], root=toy_root, tables=[TOY], execute=_never) == 1
    assert "differs from what its runs give" in capsys.readouterr().out
    assert readme.read_text(encoding="utf-8") == edited


def test_check_fails_when_a_table_has_no_runs(tmp_path, capsys):
    root = _root(tmp_path)
    assert main(["--check"], root=root, tables=[TOY], execute=_never) == 1
    assert "cannot check" in capsys.readouterr().out
    assert (root / "README.md").read_text(encoding="utf-8") == README


def test_render_rewrites_a_table_from_its_runs_even_of_another_commit(toy_root, monkeypatch):
    readme = toy_root / "README.md"
    made = readme.read_text(encoding="utf-8")
    readme.write_text(made.replace("| AD, λ = 0.1 | ", "| AD, λ = 0.1 | 9", 1), encoding="utf-8")
    monkeypatch.setattr(results, "code_identity", lambda: {**CODE, "commit": "f" * 40})
    assert main(["--render"], root=toy_root, tables=[TOY], execute=_never) == 0
    assert readme.read_text(encoding="utf-8") == made  # its footer still names the runs' commit


def test_render_refuses_a_table_without_finished_runs(tmp_path, capsys):
    root = _root(tmp_path)
    assert main(["--render"], root=root, tables=[TOY], execute=_never) == 2
    assert "no finished run in ablation" in capsys.readouterr().err
    assert (root / "README.md").read_text(encoding="utf-8") == README


def _fake_ablation(calls):
    def execute(args, cwd):
        calls.append(list(args))
        out = cwd / args[args.index("--out") + 1]
        row = dict(run="AD", mean=1.0, variance=0.5, wall_time=2.0, evaluations=3)
        atomic_write_json(
            out / "ablation.json", {"rows": [{**row, "iterations": 1, "status": "x"}]}
        )
        return 0

    return execute


def test_another_commit_clears_the_run_and_runs_it_again(toy_root, monkeypatch):
    out = toy_root / RESULTS / "toy-ablation" / "ablation"
    (out / "left-over").write_text("from the old commit")
    monkeypatch.setattr(results, "code_identity", lambda: {**CODE, "commit": "f" * 40})
    calls: list = []
    assert main([], root=toy_root, tables=[TOY], execute=_fake_ablation(calls)) == 0
    assert calls == [TOY.commands[0].argv(TOY.name)]
    assert not (out / "left-over").exists()
    assert (
        "| AD | 1.000 | 0.500 | 2.0 s | 3 (1 iterations, x) |"
        in (toy_root / "README.md").read_text()
    )
    assert json.loads((out / STAMP).read_text())["commit"] == "f" * 40


def test_an_unfinished_run_of_the_same_commit_is_resumed_not_cleared(tmp_path, monkeypatch):
    monkeypatch.setattr(results, "code_identity", lambda: dict(CODE))
    root = _root(tmp_path)
    out = root / RESULTS / "toy-ablation" / "ablation"
    argv = TOY.commands[0].argv(TOY.name)
    atomic_write_json(out / STAMP, {"command": argv, **CODE, "inputs": {}, "started": "then"})
    (out / "checkpoint").write_text("what the interrupted run saved")
    calls: list = []
    assert main([], root=root, tables=[TOY], execute=_fake_ablation(calls)) == 0
    assert calls == [argv]
    assert (out / "checkpoint").exists()
    stamp = json.loads((out / STAMP).read_text())
    assert stamp["resumed"] is True and "finished" in stamp
    assert "unknown (resumed)" not in (root / "README.md").read_text()


def test_a_failed_command_keeps_its_work_and_the_markdown(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(results, "code_identity", lambda: dict(CODE))
    root = _root(tmp_path)
    assert main([], root=root, tables=[TOY], execute=lambda args, cwd: 1) == 2
    assert "failed with exit status 1" in capsys.readouterr().err
    assert (root / "README.md").read_text(encoding="utf-8") == README
    stamp = json.loads((root / RESULTS / "toy-ablation" / "ablation" / STAMP).read_text())
    assert "finished" not in stamp


def _summary(out: Path, mean, bound, timings=(1.0, 20.0, 100.0), status="converged"):
    """A summary.json with the fields `assay run` writes (`pipeline._summary`)."""
    atomic_write_json(
        out / "summary.json",
        {
            "initial": {"mean": mean[0], "variance": mean[0] / 10, "bound": bound[0]},
            "optimized": {"mean": mean[1], "variance": mean[1] / 10, "bound": bound[1]},
            "improvement": bound[0] / bound[1],
            "optimization": {"status": status, "iterations": 7, "evaluations": 9},
            "timings": dict(zip(("compile", "optimize", "certify"), timings, strict=True)),
        },
    )


def _sensitivity(out: Path, bound, prob_bounded, endpoint, challenge=None):
    atomic_write_json(
        out / "certificate-sensitivity.json",
        {
            "bound": bound,
            "prob_bounded": prob_bounded,
            "confidence": 0.97,
            "endpoint_bound": endpoint,
            "challenge": challenge,
        },
    )


def test_the_case_2_table_states_a_credible_end_point_and_the_whole_run_time(tmp_path):
    runs = {label: tmp_path / label for label in ("paper", "network-key-18", "corrected")}
    runs["paper-position"] = tmp_path / "paper-position"
    for index, out in enumerate(runs.values()):
        _summary(out, (0.1131, 0.04094), (3.42, 2.9061))
        atomic_write_json(out / STAMP, {"seconds": 238.0 + index, "resumed": False})
    _sensitivity(runs["paper"], 0.01294, 0.0, None)
    _sensitivity(runs["network-key-18"], 0.00704, 0.5, 0.02)
    _sensitivity(runs["corrected"], 0.0089, 1.0, 0.00952)
    _sensitivity(runs["paper-position"], 0.0843, 0.2, None)
    lines = results.render_manipulation(runs).splitlines()
    assert lines[2] == (
        "| mean squared error, initial -> optimized | 0.1635 -> 0.0964 | 0.113 -> 0.0409 "
        "| 0.113 -> 0.0409 | 0.113 -> 0.0409 |"
    )
    assert "| 3.42 -> 2.91 |" in lines[4]
    assert lines[5].endswith(
        "| 0.0129 | 0.00704 | 0.00890 (ξ < 0 credibly; fitted end point 0.00952, "
        "a model extrapolation) |"
    )
    assert lines[6] == (
        "| the same for the final position error (m per unit friction), 300 blocks | | 0.0843 | | |"
    )
    assert lines[7].endswith("| 20.0 s (converged, 7 iterations) |")
    assert lines[8].endswith("| | 3 min 58 s | 3 min 59 s | 4 min 0 s |")
    # A challenge that found a pair above the end point says so in place of "extrapolation".
    _sensitivity(runs["corrected"], 0.0089, 1.0, 0.00952, {"refuted": True, "worst": 0.009838})
    refuted = results.render_manipulation(runs).splitlines()[5]
    assert refuted.endswith("fitted end point 0.00952, refuted by a pair at 0.00984) |")
    _sensitivity(runs["corrected"], 0.0089, 1.0, 0.00952, {"refuted": False, "worst": None})
    assert results.render_manipulation(runs).splitlines()[5] == lines[5]


def test_the_case_1_table_keeps_its_rows_and_the_papers_column(tmp_path):
    runs = {"paper": tmp_path / "paper", "corrected": tmp_path / "corrected"}
    _summary(runs["paper"], (3.9004, 3.0780), (1.7786, 0.21061), timings=(27.0, 36.07, 115.4))
    _summary(runs["corrected"], (3.165, 2.689), (2.26, 0.147))
    table = results.render_agv(runs).splitlines()
    assert table[0] == (
        "| | original (paper) | assay, `paper` variant | assay, `corrected` variant |"
    )
    assert (
        table[2]
        == "| mean cost, initial -> optimized | 3.94 -> 3.145 | 3.900 -> 3.078 | 3.165 -> 2.689 |"
    )
    assert (
        table[5] == "| 97% bound on max estimation error, optimized | 0.209 m | 0.211 m | 0.147 m |"
    )
    assert table[6] == "| improvement (initial bound / optimized bound) | 8.4x | 8.4x | 15.4x |"
    assert (
        table[8]
        == "| certification of both designs (2 x 1.2 million runs) | | 1 min 55 s | 1 min 40 s |"
    )


def test_a_file_that_lacks_a_field_is_named(tmp_path):
    atomic_write_json(tmp_path / "summary.json", {"initial": {}})
    with pytest.raises(ResultsError, match=r"summary\.json has no optimized"):
        results.render_agv({"paper": tmp_path, "corrected": tmp_path})


def test_a_tail_objectives_table_shows_each_tail_in_sample_and_held_out(tmp_path):
    table = results.tail_objectives(
        "tail-toy",
        ("docs/risk.md",),
        ("toy",),
        "peak",
        {"plain": "mean", "tail": "mean + cvar(0.9)"},
    )
    argv = {command.label: command.argv("tail-toy") for command in table.commands}
    assert argv["plain"][argv["plain"].index("--risk") + 1] == "mean + 0*cvar(0.99, peak)"
    assert argv["tail-certificate"][argv["tail-certificate"].index("--design") + 1] == (
        "runs/results/tail-toy/tail/design.json"
    )
    runs = {label: tmp_path / label for label in argv}
    watched = "cvar(0.99, peak)"
    for index, label in enumerate(("plain", "tail")):
        atomic_write_json(
            runs[label] / "optimize.json",
            {
                "status": "converged",
                "initial": {"mean": 2.0, "variance": 1.0, "terms": {watched: 5.0}},
                "optimized": {"mean": 1.0 + index, "variance": 0.5, "terms": {watched: 3.0}},
                "held_out": {"initial": {watched: 5.5}, "optimized": {watched: 4.0 - index}},
                "timings": {"optimize": 12.0},
            },
        )
    for label, bound in (("initial", 9.0), ("plain-certificate", 7.0), ("tail-certificate", 6.0)):
        atomic_write_json(runs[label] / "certificate-worst-case.json", {"bound": bound})
    lines = table.render(runs).splitlines()
    assert lines[0].startswith("| objective | mean cost | variance | CVaR 0.99 of peak")
    assert lines[2] == "| initial design | 2.00 | 1.00 | 5.00 / 5.50 | 9.00 | |"
    assert lines[3] == "| `mean` | 1.00 | 0.500 | 3.00 / 4.00 | 7.00 | 12.0 s (converged) |"
    assert lines[4].startswith("| `mean + cvar(0.9)` | 2.00 | 0.500 | 3.00 / 3.00 | 6.00 |")


def test_the_starts_table_sets_each_seeds_one_start_beside_its_several_and_the_spread(tmp_path):
    table = results.several_starts("starts-toy", ("docs/risk.md",), ("toy",), range(5))
    argv = {command.label: command.argv("starts-toy") for command in table.commands}
    assert argv["starts-2"][:6] == ["run", "toy", "--seed", "2", "--no-challenge", "--starts"]
    assert "--starts" not in argv["one-start-2"]
    runs = {}
    for seed in range(5):
        for arm, bound in (("one-start", 0.15 + 0.1 * (seed % 2)), ("starts", 0.15)):
            out = runs[f"{arm}-{seed}"] = tmp_path / f"{arm}-{seed}"
            candidates = [
                {"bound": 0.16, "winner": True},
                {"bound": 0.3, "winner": False},
            ]
            atomic_write_json(
                out / "summary.json",
                {
                    "initial": {"bound": 2.4},
                    "optimized": {"mean": 2.69, "bound": bound},
                    "optimization": {"status": "stalled" if seed == 4 else "converged"},
                    "candidates": candidates if arm == "starts" else [],
                },
            )
    lines = table.render(runs).splitlines()
    assert lines[0].startswith(
        "| seed | initial design: 97% bound | one start: mean cost, status | one start: 97% bound |"
    )
    assert lines[2] == "| 0 | 2.40 | 2.69, converged | 0.150 | 2.69 | **0.160**, 0.300 | 0.150 |"
    assert lines[3].startswith("| 1 | 2.40 | 2.69, converged | 0.250 |")
    assert lines[6].startswith("| 4 | 2.40 | 2.69, stalled |")
    assert lines[7] == "| spread over seeds | | | 0.150 to 0.250 | | | 0.150 to 0.150 |"
    one_seed = results.several_starts("s", ("docs/risk.md",), ("toy",), range(1)).render(runs)
    assert len(one_seed.splitlines()) == 3  # no spread over one seed
