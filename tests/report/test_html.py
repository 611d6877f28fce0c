"""The HTML report: its content from a real run directory, and how a browser renders it."""

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from assay.pipeline import RunConfig, ablate, run
from assay.report.html import render_report, write_report

SMALL = dict(case="toy", blocks=30, block_size=20, holdout=10, samples=64)
CHROMIUM_HELP = (
    "the browser test needs Chromium: install it with "
    "`apt-get update && apt-get install -y chromium` (Debian's package, /usr/bin/chromium)"
)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("toy-run")
    run(RunConfig(**SMALL), out)
    ablate(RunConfig(**{**SMALL, "max_iterations": 3}), out)
    return out


@pytest.fixture(scope="module")
def report(run_dir):
    path = write_report(run_dir)
    return path, path.read_text(encoding="utf-8")


def _copy(run_dir: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy, ignore=shutil.ignore_patterns("report.html"))
    return copy


# --- content ------------------------------------------------------------------------------------


def test_report_is_one_file_with_every_section(run_dir, report):
    path, text = report
    assert path == run_dir / "report.html"
    for section in [
        "summary",
        "problem",
        "optimization",
        "designs",
        "figures",
        "certificates",
        "ablation",
        "provenance",
    ]:
        assert f'<section id="{section}">' in text, section
    # self-contained: every image is embedded, nothing is fetched
    sources = re.findall(r'<img src="([^"]*)"', text)
    pictures = sorted((run_dir / "figures").glob("*.png"))
    # history, the case's figures, and per certificate its CDF and histogram, the GEV
    # diagnostics and the threshold model's two figures (when it was fitted); the toy case has
    # no run_figure hook, so its worst runs have no figures
    per_certificate = 0
    for path in run_dir.glob("certificate-*.json"):
        checks = json.loads(path.read_text())["diagnostics"]
        per_certificate += 2 + ("error" not in checks["gev"]) + 2 * ("error" not in checks["pot"])
    assert len(sources) == 1 + len(pictures) + per_certificate
    assert all(source.startswith("data:image/png;base64,") for source in sources)
    assert not re.search(r'(src|href)="(https?:|file:|//)', text)


def test_report_states_what_the_files_hold(run_dir, report):
    _, text = report
    certificate = json.loads((run_dir / "certificate-optimized.json").read_text())
    optimize = json.loads((run_dir / "optimize.json").read_text())
    design = json.loads((run_dir / "design.json").read_text())
    # the statement and the KS rows, escaped as the page shows them
    from html import escape

    assert escape(certificate["statement"]) in text
    for row in certificate["soundness"]["rows"]:
        assert escape(row["null_hypothesis"]) in text
        assert escape(row["conclusion"]) in text
        assert f"{row['p_value']:.3g}" in text
    # the toy's bounds [0, 10] (from the loaded case), both designs, the distributions
    designs = text[text.index('<section id="designs">') : text.index('<section id="figures">')]
    assert f"{optimize['settings']['initial_design'][0]:.3g}" in designs
    assert f"{design['flat'][0]:.3g}" in designs
    problem = text[text.index('<section id="problem">') : text.index('<section id="optimization">')]
    assert re.search(r'<td class="num">0</td><td class="num">10</td>', problem)
    assert "initial_state" in problem and "Normal" in problem and "Independent" in problem
    assert "assay.cases.toy.simulate" in problem and "assay.cases.toy.cost" in problem
    # provenance: the settings (config.toml, once) and the versions
    provenance = text[text.index('<section id="provenance">') :]
    assert "seed = 0" in provenance and "seed</th>" not in provenance
    assert "version: jax" in provenance


def test_ablation_table_has_a_row_per_run(run_dir, report):
    _, text = report
    rows = json.loads((run_dir / "ablation.json").read_text())["rows"]
    ablation = text[text.index('<section id="ablation">') : text.index('<section id="provenance">')]
    assert ablation.count("<tr>") == 1 + len(rows)
    for row in rows:
        assert f"<td>{row['run']}</td>" in ablation
        assert f"{row['mean']:.3g}" in ablation


def test_no_ablation_section_without_ablation_json(run_dir, tmp_path):
    copy = _copy(run_dir, tmp_path)
    (copy / "ablation.json").unlink()
    text = render_report(copy)
    assert 'id="ablation"' not in text
    assert 'id="certificates"' in text


def test_every_text_from_the_run_is_escaped(run_dir, tmp_path):
    copy = _copy(run_dir, tmp_path)
    hostile = '<script>alert("x")</script> & <b>bold</b>'
    path = copy / "certificate-optimized.json"
    data = json.loads(path.read_text())
    data["statement"] = hostile
    data["fit"]["warnings"] = [hostile]
    path.write_text(json.dumps(data))
    design = json.loads((copy / "design.json").read_text())
    design["case"] = "no<such>case.py:make"
    (copy / "design.json").write_text(json.dumps(design))
    (copy / "figures" / "a<b>.png").write_bytes(
        (copy / "figures" / "certificate-cdf.png").read_bytes()
    )
    text = render_report(copy)
    assert "<script>alert" not in text and "<b>bold" not in text and "no<such>" not in text
    assert "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp; &lt;b&gt;bold" in text
    assert text.count("&lt;script&gt;alert") >= 3  # summary, statement, fit warning
    assert "a&lt;b&gt;.png" in text
    # the case no longer loads: the page says why and still shows the saved design
    assert "could not be loaded" in text and "no&lt;such&gt;case.py:make" in text
    assert f"{design['flat'][0]:.3g}" in text
    assert text.count("<script>") == 1  # only the page's own check script


def test_without_loading_the_case(run_dir, tmp_path):
    text = render_report(run_dir, load_case=False)
    assert "could not be loaded (not loaded (load_case=False))" in text
    assert "<code>theta[0]</code>" in text  # the names summary.json saved
    assert "<th>exogenous parameter</th>" not in text
    copy = _copy(run_dir, tmp_path)
    summary = json.loads((copy / "summary.json").read_text())
    del summary["design_names"]
    (copy / "summary.json").write_text(json.dumps(summary))
    design = json.loads((copy / "design.json").read_text())
    design["entries"] = {"gain": design["flat"][0]}
    (copy / "design.json").write_text(json.dumps(design))
    assert "<code>gain</code>" in render_report(copy, load_case=False)  # design.json's names
    # a design.json of an older version, without entries: the paths of its tree
    del design["entries"]
    design["design"] = {"k": design["flat"][0]}
    (copy / "design.json").write_text(json.dumps(design))
    assert "<code>k</code>" in render_report(copy, load_case=False)


def test_the_agv_design_is_shown_by_its_entries_names(tmp_path):
    from assay.cases import load_problem
    from assay.runs import save_design

    problem = load_problem("agv")
    save_design(tmp_path / "design.json", problem, problem.design, "agv", {})
    for load_case in (True, False):
        text = render_report(tmp_path, load_case=load_case)
        designs = text[text.index('<section id="designs">') : text.index('<section id="figures">')]
        for name in ("k_p", "v_scale", "b1x", "b1y", "b2x", "b2y"):
            assert f"<code>{name}</code>" in designs, (name, load_case)
        assert "θ[" not in text and "theta[" not in text


def test_refuses_a_folder_that_is_not_a_run(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        write_report(tmp_path / "missing")
    with pytest.raises(ValueError, match="not a run directory"):
        write_report(tmp_path)


def test_optimization_only_directory(run_dir, tmp_path):
    copy = tmp_path / "optimize-only"
    copy.mkdir()
    for name in ["design.json", "history.csv", "optimize.json"]:
        shutil.copy(run_dir / name, copy / name)
    text = render_report(copy)
    assert "no certificates" in text
    assert len(re.findall(r"<img ", text)) == 1  # the history figure


def _article(text: str, label: str) -> str:
    start = text.index(f'<article class="certificate" id="certificate-{label}">')
    return text[start : text.index("</article>", start)]


def test_design_names_from_the_problem(run_dir, tmp_path):
    from assay.cases import load_problem

    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["design_names"] == list(load_problem("toy").entry_names)
    copy = _copy(run_dir, tmp_path)
    summary["design_names"] = ["gain"]
    (copy / "summary.json").write_text(json.dumps(summary))
    text = render_report(copy)
    designs = text[text.index('<section id="designs">') : text.index('<section id="figures">')]
    assert "<code>gain</code>" in designs and "theta[0]" not in designs


def test_worst_runs_table(run_dir, report):
    _, text = report
    record = json.loads((run_dir / "worst_runs.json").read_text())
    assert sorted(record) == ["initial", "optimized"]
    for label, worst in record.items():
        certificate = json.loads((run_dir / f"certificate-{label}.json").read_text())
        every = np.concatenate([certificate["maxima"], certificate["holdout_maxima"]])
        order = np.argsort(-every, kind="stable")[:5]
        assert worst["blocks"] == order.tolist() and worst["values"] == every[order].tolist()
        assert np.shape(worst["exogenous"]["noise"]) == (5, 20)
        assert worst["figures"] == []  # the toy case has no run_figure hook
        article = _article(text, label)
        table = article[article.index("<h4>Worst runs</h4>") : article.index("<h4>Fit diag")]
        # the scalar name spans both header rows, the 20 noise values are summarized
        assert '<th rowspan="2"><code>initial_state</code></th>' in table
        assert '<th colspan="2"><code>noise</code></th><tr><th>rms</th><th>max |·|</th>' in (
            table.replace("</tr>", "")
        )
        rows = re.findall(r"<tr><td.*?</tr>", table)
        assert len(rows) == 5
        for row, block, index, value, initial_state, noise in zip(
            rows,
            worst["blocks"],
            worst["runs"],
            worst["values"],
            worst["exogenous"]["initial_state"],
            worst["exogenous"]["noise"],
            strict=True,
        ):
            cells = re.findall(r'<td class="num">([^<]*)</td>', row)
            rms = float(np.sqrt(np.mean(np.square(noise))))
            shown = [value, initial_state, rms, float(np.max(np.abs(noise)))]
            assert cells[1:] == [str(block), str(index)] + [f"{x:.3g}" for x in shown]


def test_worst_runs_that_were_not_found_are_named(run_dir, tmp_path):
    copy = _copy(run_dir, tmp_path)
    record = json.loads((copy / "worst_runs.json").read_text())
    record["initial"] = {"error": "blocks <ran> elsewhere"}
    (copy / "worst_runs.json").write_text(json.dumps(record))
    (copy / "certificate-optimized.json").unlink()
    text = render_report(copy)
    assert "The worst runs were not found: blocks &lt;ran&gt; elsewhere" in _article(
        text, "initial"
    )
    (copy / "worst_runs.json").unlink()
    assert "worst_runs.json has no worst runs" in render_report(copy)


def test_worst_pairs_of_a_sensitivity_certificate(run_dir, tmp_path):
    import jax

    from assay.cases import load_problem
    from assay.certify.sampling import slope_maxima
    from assay.certify.worst import worst_runs

    toy = load_problem("toy")
    key = jax.random.key(0)
    nominal = {"noise": np.zeros(20)}
    sample = slope_maxima(
        toy, toy.design, key=key, vary=["initial_state"], nominal=nominal, blocks=4, block_size=10
    )
    worst = worst_runs(toy, toy.design, key, sample, count=2, nominal=nominal)
    copy = _copy(run_dir, tmp_path)
    record = json.loads((copy / "worst_runs.json").read_text())
    record["initial"] = {**worst.to_dict(), "figures": []}
    (copy / "worst_runs.json").write_text(json.dumps(record))
    article = _article(render_report(copy), "initial")
    table = article[article.index("<h4>Worst runs</h4>") : article.index("<h4>Fit diag")]
    # a pair is two rows, φ1 and φ2, under one rank, block, pair and slope; only the varied
    # name is shown
    assert len(re.findall(r"<tr>", table)) == 1 + 2 * 2
    assert table.count('<td rowspan="2" class="num">') == 2 * 4
    assert "φ1: draw " in table and "φ2: draw " in table
    assert "<code>initial_state</code>" in table and "<code>noise</code>" not in table
    assert f"{worst.pair_values[0, 1]:.3g}" in table


def test_worst_run_figures_from_the_case_hook(run_dir, tmp_path, toy_with_runs):
    from assay.cases import load_problem
    from assay.pipeline import write_worst_runs

    copy = _copy(run_dir, tmp_path)
    config = RunConfig(**{**SMALL, "case": toy_with_runs})
    problem = load_problem(config.case)
    designs = {"initial": problem.design, "optimized": problem.design}  # the optimized is not
    write_worst_runs(config, problem, designs, copy)
    record = json.loads((copy / "worst_runs.json").read_text())
    assert record["initial"]["figures"] == [f"worst_runs/initial-{r}.png" for r in range(1, 6)]
    assert (copy / "worst_runs" / "initial-5.png").read_bytes()[:4] == b"\x89PNG"
    # the optimized certificate is of another design: its store is refused, and that is said
    assert "belongs to a different run" in record["optimized"]["error"]
    assert record["initial"] == {
        **json.loads((run_dir / "worst_runs.json").read_text())["initial"],
        "figures": record["initial"]["figures"],
    }
    text = render_report(copy)
    initial, optimized = _article(text, "initial"), _article(text, "optimized")
    assert len(re.findall(r"<img ", initial)) == len(re.findall(r"<img ", optimized)) + 5
    assert f"worst run 1: block {record['initial']['blocks'][0]}, run " in initial
    assert "The worst runs were not found" in optimized


def test_the_run_that_refutes_an_end_point_is_drawn_and_shown(run_dir, tmp_path, toy_with_runs):
    import dataclasses

    import jax

    from assay.cases import load_problem
    from assay.certify.certificate import Certificate
    from assay.certify.challenged import Challenge
    from assay.pipeline import write_worst_runs

    copy = _copy(run_dir, tmp_path)
    config = RunConfig(**{**SMALL, "case": toy_with_runs})
    problem = load_problem(config.case)
    path = copy / "certificate-initial.json"
    phis = problem.sample_exogenous(jax.random.key(5), 1)
    draw = {name: np.asarray(value[0]) for name, value in phis.items()}
    found = Challenge(0.5, "mala", 4, 10, 40, 3, True, 0.75, -20.0, draw)
    dataclasses.replace(Certificate.load(path), challenge=found).save(path)
    write_worst_runs(config, problem, {"initial": problem.design}, copy)
    record = json.loads((copy / "worst_runs.json").read_text())["initial"]
    assert record["challenge_figure"] == "worst_runs/initial-challenge.png"
    assert (copy / "worst_runs" / "initial-challenge.png").read_bytes()[:4] == b"\x89PNG"
    initial = _article(render_report(copy), "initial")
    caption = "the run that refutes the end point: cost = 0.75 above 0.5, found by the mala search"
    assert caption in initial
    before = _article(render_report(run_dir), "initial")  # the toy case draws no runs
    assert len(re.findall(r"<img ", initial)) == len(re.findall(r"<img ", before)) + 5 + 1


def test_numbers_have_three_significant_digits(report):
    _, text = report
    cells = re.findall(r'<td class="num"[^>]*>([^<]*)</td>', text)
    assert len(cells) > 100
    for cell in cells:
        if re.fullmatch(r"-?\d{1,3}(,\d{3})*", cell):  # a count
            continue
        mantissa = re.fullmatch(r"-?(\d+)(?:\.(\d+))?(?:e[+-]\d+)?", cell)
        assert mantissa, cell
        digits = (mantissa.group(1) + (mantissa.group(2) or "")).lstrip("0")
        assert len(digits) <= 3, cell


def test_no_row_says_the_same_thing_twice(run_dir, report):
    from html import escape

    from assay.certify.rules import RULES

    _, text = report
    design = json.loads((run_dir / "design.json").read_text())
    assert text.count(design["sha256"]) == 1  # in the provenance table only
    for table in re.findall(r"<table.*?</table>", text):
        rows = re.findall(r"<tr>.*?</tr>", table)
        assert len(rows) == len(set(rows)), table[:200]
    # no row label twice in a section (in a certificate's article, for the certificates)
    parts = re.findall(r'<section id="[a-z]+">.*?</section>', text, flags=re.S)
    parts += re.findall(r"<article.*?</article>", text, flags=re.S)
    for part in parts:
        if part.startswith('<section id="certificates">'):
            continue
        labels = re.findall(r'<th scope="row">([^<]*)</th>', part)
        assert len(labels) == len(set(labels)), labels
    for label in ("initial", "optimized"):
        article = _article(text, label)
        certificate = json.loads((run_dir / f"certificate-{label}.json").read_text())
        for meaning in RULES.values():  # each rule's number has its one line
            assert article.count(escape(meaning)) == 1, meaning
        # the threshold model's bound is given once: in the bound table's pot row
        pot = f"{certificate['bounds']['pot']:.3g}"
        assert f'<td>bound, pot rule</td><td class="num">{pot}</td>' in article
        threshold = re.search(r"threshold model</th><td>([^<]*)</td>", article).group(1)
        assert pot not in threshold and "pot rule" in threshold
        # the heading gives the kind and the metric; no row repeats them
        assert '<th scope="row">kind</th>' not in article
        # the stated rule's line says which number it stated and why
        reason = escape(certificate["stated"]["reason"])
        assert f"{escape(RULES['guarded'])}. Here: {reason}" in article
        assert article.count(reason) == 2  # there and in the statement


# --- in a browser -------------------------------------------------------------------------------


def _chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    if Path("/usr/bin/chromium").is_file():
        return "/usr/bin/chromium"
    pytest.fail(CHROMIUM_HELP)


def _browser(tmp_path: Path, *arguments: str, width: int) -> subprocess.CompletedProcess:
    command = [
        _chromium(),
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={tmp_path / 'chromium-profile'}",
        f"--window-size={width},3000",
        *arguments,
    ]
    return subprocess.run(command, capture_output=True, text=True, timeout=120, check=True)


def _check(tmp_path: Path, path: Path, width: int) -> dict:
    done = _browser(
        tmp_path,
        "--run-all-compositor-stages-before-draw",
        "--virtual-time-budget=5000",
        "--dump-dom",
        path.resolve().as_uri() + "?check",
        width=width,
    )
    match = re.search(r'<pre id="assay-check"[^>]*>([^<]+)</pre>', done.stdout)
    assert match, "the check script wrote nothing: " + done.stdout[-500:]
    return json.loads(match.group(1).replace("&quot;", '"'))


@pytest.mark.parametrize("width", [1200, 500])  # 500: headless Chromium's narrowest
def test_browser_loads_every_figure_and_nothing_overflows(report, tmp_path, width):
    path, _ = report
    check = _check(tmp_path, path, width)
    assert check["images"] == len(re.findall(r"<img ", report[1])) >= 4
    assert check["loaded"] == check["images"]
    assert check["innerWidth"] == width
    assert check["scrollWidth"] <= check["innerWidth"], check
    assert check["wide"] == [], check


def test_long_names_wrap_in_a_narrow_window(run_dir, tmp_path):
    copy = _copy(run_dir, tmp_path)
    design = json.loads((copy / "design.json").read_text())
    design["case"] = "problems/" + "a_rather_long_problem_file_name_" * 4 + "robot.py:make"
    (copy / "design.json").write_text(json.dumps(design))
    check = _check(tmp_path, write_report(copy, load_case=False), 500)
    assert check["scrollWidth"] <= check["innerWidth"], check
    assert check["wide"] == [], check


def test_browser_screenshot_is_not_blank(report, tmp_path):
    path, _ = report
    shot = tmp_path / "report.png"
    _browser(tmp_path, f"--screenshot={shot}", path.resolve().as_uri(), width=1200)
    assert shot.is_file() and shot.stat().st_size > 10_000
    pixels = imread(shot)[..., :3]
    assert pixels.shape[:2] == (3000, 1200)
    ink = np.any(pixels < 0.8, axis=-1)  # anything clearly darker than the near-white page
    assert 0.01 < ink.mean() < 0.6
    assert ink[:300].any() and ink[1500:].any()  # the page is drawn top to bottom


def test_a_variance_the_design_does_not_move_is_drawn():
    from assay.report._sections import _history_png

    # Two variances a rounding error apart: no log axis can span them.
    variance = np.array([0.07391645312945004, 0.07391645312945005])
    history = {
        "iteration": np.array([1.0, 2.0]),
        "objective": np.array([0.54, 0.53]),
        "mean": np.array([0.53, 0.52]),
        "variance": variance,
    }
    assert _history_png(history, {}, None)[:4] == b"\x89PNG"


def test_an_incomplete_failure_record_is_named_not_fatal(run_dir, tmp_path):
    copy = _copy(run_dir, tmp_path)
    (copy / "failure.json").write_text(json.dumps({"metric": "cost", "threshold": 1.0}))
    text = render_report(copy)
    section = text[text.index('<section id="failure">') :]
    assert "failure.json is incomplete: KeyError(&#x27;probability&#x27;)" in section
