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
    # history, the case's figures, and per certificate its CDF, the GEV diagnostics and the
    # threshold model's two figures (when it was fitted)
    per_certificate = 0
    for path in run_dir.glob("certificate-*.json"):
        checks = json.loads(path.read_text())["diagnostics"]
        per_certificate += 1 + ("error" not in checks["gev"]) + 2 * ("error" not in checks["pot"])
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
        assert f"{row['p_value']:.6g}" in text
    # the toy's bounds [0, 10] (from the loaded case), both designs, the distributions
    designs = text[text.index('<section id="designs">') : text.index('<section id="figures">')]
    assert f"{optimize['settings']['initial_design'][0]:.6g}" in designs
    assert f"{design['flat'][0]:.6g}" in designs
    problem = text[text.index('<section id="problem">') : text.index('<section id="optimization">')]
    assert re.search(r'<td class="num">0</td><td class="num">10</td>', problem)
    assert "initial_state" in problem and "Normal" in problem and "Independent" in problem
    assert "assay.cases.toy.simulate" in problem and "assay.cases.toy.cost" in problem
    # provenance: the seed and the versions
    provenance = text[text.index('<section id="provenance">') :]
    assert re.search(r"seed</th><td class=\"num\">0</td>", provenance)
    assert "version: jax" in provenance


def test_ablation_table_has_a_row_per_run(run_dir, report):
    _, text = report
    rows = json.loads((run_dir / "ablation.json").read_text())["rows"]
    ablation = text[text.index('<section id="ablation">') : text.index('<section id="provenance">')]
    assert ablation.count("<tr>") == 1 + len(rows)
    for row in rows:
        assert f"<td>{row['run']}</td>" in ablation
        assert f"{row['mean']:.6g}" in ablation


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
    assert f"{design['flat'][0]:.6g}" in text
    assert text.count("<script>") == 1  # only the page's own check script


def test_without_loading_the_case(run_dir):
    text = render_report(run_dir, load_case=False)
    assert "could not be loaded (not loaded (load_case=False))" in text
    assert "θ[0]" in text  # names from design.json's tree
    assert "<th>exogenous parameter</th>" not in text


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
