"""A run directory as one self-contained HTML page: `write_report(run_dir)` writes `report.html`.

The page is built from the files a run saved (config.toml, design.json, history.csv,
optimize.json, certificate-*.json, summary.json, worst_runs.json, ablation.json, failure.json,
figures/*.png, worst_runs/*.png, failure/*.png) and runs no simulation. Figures are embedded as
base64 PNG, so the file can be mailed or archived alone. Every piece of text from the run is
escaped. When the case can be loaded (`load_problem`), the page also lists the design's bounds
and structure, the exogenous distributions and the simulator and cost; a case that cannot be
loaded is named with the reason, and the rest of the page is unchanged. Numbers are written as
the certificate writes them (three significant digits), design entries by their names
(`DesignProblem.entry_names`).

Opening the page with `?check` in its address (`report.html?check`) runs a small script that
writes, into the element `#assay-check`, a JSON record of whether every image loaded and whether
anything is wider than the window; the browser test reads it.
"""

from __future__ import annotations

import os
from pathlib import Path

from assay.report._certificates import _certificates_section
from assay.report._failure import _failure_section
from assay.report._markup import _e
from assay.report._run_directory import _Run
from assay.report._sections import (
    _ablation_section,
    _candidates_section,
    _designs_section,
    _figures_section,
    _optimization_section,
    _problem_section,
    _provenance_section,
    _summary_section,
)

__all__ = ["render_report", "write_report"]


# --- public entry points ------------------------------------------------------------------------


def write_report(run_dir: str | os.PathLike[str], *, load_case: bool = True) -> Path:
    """Write `report.html` into a run directory, from its saved files alone.

    Args:
        run_dir: a directory written by `assay.pipeline.run` (or by `assay optimize`, whose
            directory has no certificates; the page then says so).
        load_case: whether to load the run's case (`load_problem(case, **options)`) for the
            design's bounds and names and the exogenous distributions; nothing is simulated.

    Returns:
        The path of `report.html`.

    Raises:
        ValueError: if `run_dir` is not a directory or holds neither design.json nor any
            certificate.

    Example:
        >>> write_report("runs/toy")  # doctest: +SKIP
        PosixPath('runs/toy/report.html')
    """
    from assay._io import atomic_write_bytes

    folder = Path(run_dir)
    path = folder / "report.html"
    atomic_write_bytes(path, render_report(folder, load_case=load_case).encode("utf-8"))
    return path


def render_report(run_dir: str | os.PathLike[str], *, load_case: bool = True) -> str:
    """The report page of a run directory as HTML text (what `write_report` writes).

    Example:
        >>> text = render_report("runs/toy")  # doctest: +SKIP
        >>> text.startswith("<!DOCTYPE html>")  # doctest: +SKIP
        True
    """
    folder = Path(run_dir)
    if not folder.is_dir():
        raise ValueError(f"run directory {str(folder)!r} does not exist")
    run = _Run(folder, load_case)
    if run.design is None and not run.certificates:
        raise ValueError(
            f"{str(folder)!r} is not a run directory: it has neither design.json nor "
            "certificate-*.json (write one with `assay run` or `assay optimize --out`)"
        )
    sections = [
        ("summary", "Summary", _summary_section(run)),
        ("problem", "Problem", _problem_section(run)),
        ("optimization", "Optimization", _optimization_section(run)),
    ]
    if (run.summary or {}).get("candidates"):
        sections.append(("candidates", "Candidates", _candidates_section(run)))
    sections += [
        ("designs", "Initial and optimized designs", _designs_section(run)),
        ("figures", "Figures of the case", _figures_section(run)),
        ("certificates", "Certificates", _certificates_section(run)),
    ]
    if (run.folder / "failure.json").is_file():
        sections.append(("failure", "How it fails", _failure_section(run)))
    if run.ablation is not None:
        sections.append(("ablation", "Ablation", _ablation_section(run.ablation)))
    sections.append(("provenance", "Provenance", _provenance_section(run)))
    nav = "".join(f'<li><a href="#{key}">{_e(title)}</a></li>' for key, title, _ in sections)
    body = "\n".join(
        f'<section id="{key}">\n<h2>{_e(title)}</h2>\n{content}\n</section>'
        for key, title, content in sections
    )
    title = f"assay report: {run.case}"
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{_e(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n<main>\n"
        f'<header><h1>{_e(title)}</h1><p class="sub">{_e(str(folder.resolve()))}</p>'
        f"<nav><ul>{nav}</ul></nav></header>\n{body}\n"
        '<pre id="assay-check" hidden></pre>\n'
        f"</main>\n<script>{_CHECK_SCRIPT}</script>\n</body>\n</html>\n"
    )


# --- style and the check script -----------------------------------------------------------------

_CSS = """
:root { color-scheme: light; --ink: #1d232b; --muted: #5b6570; --line: #d8dde3;
  --accent: #1f5fa8; --warn: #8a4b00; --bad: #a31515; --good: #1d6b2f; }
* { box-sizing: border-box; }
body { margin: 0; font: 16px/1.5 system-ui, -apple-system, "Segoe UI", sans-serif;
  color: var(--ink); background: #f6f7f9; }
main { max-width: 68rem; margin: 0 auto; padding: 1.5rem 1.25rem 4rem; background: #fff;
  min-width: 0; }
h1 { font-size: 1.7rem; margin: 0 0 0.2rem; }
h2 { font-size: 1.35rem; margin: 2.2rem 0 0.8rem; padding-bottom: 0.3rem;
  border-bottom: 2px solid var(--line); }
h3 { font-size: 1.1rem; margin: 1.6rem 0 0.6rem; }
h4 { font-size: 1rem; margin: 1.2rem 0 0.4rem; color: var(--muted); }
h1, h2, h3, p, li, figcaption, code { overflow-wrap: anywhere; }
td, th { overflow-wrap: break-word; }
.sub { color: var(--muted); margin: 0 0 0.8rem; font-size: 0.9rem; }
nav ul { list-style: none; padding: 0; margin: 0; display: flex; flex-wrap: wrap;
  gap: 0.4rem 1rem; }
nav a { color: var(--accent); text-decoration: none; }
code, pre { font-family: ui-monospace, SFMono-Regular, Menlo, Consolas, monospace;
  font-size: 0.88em; }
pre { background: #f2f4f7; padding: 0.8rem; border-radius: 4px; white-space: pre-wrap;
  overflow-wrap: anywhere; max-width: 100%; }
.table-wrap { max-width: 100%; overflow-x: auto; margin: 0.6rem 0 1rem; }
table { border-collapse: collapse; font-size: 0.92rem; min-width: 0; }
caption { caption-side: bottom; text-align: left; color: var(--muted); font-size: 0.85rem;
  padding-top: 0.3rem; }
th, td { border: 1px solid var(--line); padding: 0.3rem 0.6rem; vertical-align: top;
  text-align: left; }
thead th { background: #eef1f5; }
table.pairs th { background: #f7f8fa; font-weight: 600; max-width: 22rem; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
code.hash { font-size: 0.75em; }
img { max-width: 100%; height: auto; display: block; }
figure { margin: 1rem 0; }
figcaption { color: var(--muted); font-size: 0.88rem; margin-top: 0.3rem; }
.gallery { display: grid; grid-template-columns: repeat(auto-fit, minmax(min(100%, 26rem), 1fr));
  gap: 1rem; }
.statement { border-left: 4px solid var(--accent); background: #f1f6fc; padding: 0.6rem 0.8rem; }
.note { color: var(--muted); font-style: italic; }
.warning, ul.warnings li { color: var(--warn); }
.rejected { color: var(--bad); font-weight: 600; }
.kept { color: var(--good); }
article.certificate { border-top: 1px solid var(--line); margin-top: 1.5rem; }
"""

_CHECK_SCRIPT = """
(function () {
  if (!new URLSearchParams(window.location.search).has("check")) { return; }
  function record() {
    var images = Array.prototype.slice.call(document.images);
    var wide = Array.prototype.slice.call(document.querySelectorAll("main *")).filter(
      function (el) {
        // Inside a scrolling table wrapper, width is scrolled, not overflowed.
        var scroller = el.parentElement && el.parentElement.closest(".table-wrap");
        return !scroller && el.getBoundingClientRect().right > window.innerWidth + 1;
      }
    ).map(function (el) { return el.tagName.toLowerCase() + (el.id ? "#" + el.id : ""); });
    var out = document.getElementById("assay-check");
    out.textContent = JSON.stringify({
      images: images.length,
      loaded: images.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length,
      scrollWidth: document.documentElement.scrollWidth,
      innerWidth: window.innerWidth,
      wide: wide.slice(0, 20)
    });
  }
  if (document.readyState === "complete") { record(); }
  else { window.addEventListener("load", record); }
})();
"""
