"""A run directory as one self-contained HTML page: `write_report(run_dir)` writes `report.html`.

The page is built from the files a run saved (config.toml, design.json, history.csv,
optimize.json, certificate-*.json, summary.json, worst_runs.json, ablation.json, figures/*.png,
worst_runs/*.png) and runs no simulation. Figures are embedded as base64 PNG, so the file can
be mailed or archived alone. Every piece of text from the run is escaped. When the case can be
loaded (`load_problem`), the page also lists the design's bounds and structure, the exogenous
distributions and the simulator and cost; a case that cannot be loaded is named with the
reason, and the rest of the page is unchanged. Numbers are written as the certificate writes
them (three significant digits), design entries by their names (`DesignProblem.entry_names`).

Opening the page with `?check` in its address (`report.html?check`) runs a small script that
writes, into the element `#assay-check`, a JSON record of whether every image loaded and whether
anything is wider than the window; the browser test reads it.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import math
import os
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["render_report", "write_report"]

_ORDER = ("initial", "optimized", "sensitivity")
_HISTORY_FIELDS = ("iteration", "objective", "mean", "variance")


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


# --- reading the run directory ------------------------------------------------------------------


class _Run:
    """What the run directory holds, read once; a missing or unreadable file is `None`."""

    def __init__(self, folder: Path, load_case: bool) -> None:
        from assay.certify.certificate import Certificate

        self.folder = folder
        self.notes: list[str] = []
        self.config_text = _read_text(folder / "config.toml")
        self.config = self._toml(self.config_text)
        self.design = self._json("design.json")
        self.optimize = self._json("optimize.json")
        self.summary = self._json("summary.json")
        self.ablation = self._json("ablation.json")
        self.worst = self._json("worst_runs.json")
        self.history = self._history()
        self.certificates: dict[str, Certificate] = {}
        names = sorted(
            (
                p.name[len("certificate-") : -len(".json")]
                for p in folder.glob("certificate-*.json")
                # A run's screening certificates: its summary lists them (`_candidates_section`).
                if not p.name.startswith("certificate-candidate-")
            ),
            key=lambda label: (_ORDER.index(label) if label in _ORDER else len(_ORDER), label),
        )
        for label in names:
            try:
                self.certificates[label] = Certificate.load(folder / f"certificate-{label}.json")
            except (ValueError, KeyError, TypeError) as error:
                self.notes.append(f"certificate-{label}.json could not be read: {error}")
        record = self.design or {}
        self.case = str(record.get("case") or self.config.get("case") or "unknown case")
        options = record.get("options", self.config.get("options", {}))
        self.options: dict[str, Any] = dict(options) if isinstance(options, Mapping) else {}
        self.problem: Any = None
        self.problem_error: str | None = None
        if load_case:
            self._load_problem()
        else:
            self.problem_error = "not loaded (load_case=False)"

    def _json(self, name: str) -> Any:
        text = _read_text(self.folder / name)
        if text is None:
            return None
        try:
            return json.loads(text)
        except json.JSONDecodeError as error:
            self.notes.append(f"{name} is not valid JSON: {error}")
            return None

    def _toml(self, text: str | None) -> dict[str, Any]:
        if text is None:
            return {}
        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as error:
            self.notes.append(f"config.toml is not valid TOML: {error}")
            return {}

    def _history(self) -> dict[str, np.ndarray] | None:
        text = _read_text(self.folder / "history.csv")
        if text is None:
            return None
        rows = list(csv.DictReader(io.StringIO(text)))
        if not rows:
            return {field: np.zeros(0) for field in _HISTORY_FIELDS}
        try:
            return {
                field: np.array([float(row[field]) for row in rows]) for field in _HISTORY_FIELDS
            }
        except (KeyError, TypeError, ValueError) as error:
            self.notes.append(f"history.csv lacks the columns {_HISTORY_FIELDS}: {error}")
            return None

    def _load_problem(self) -> None:
        from assay.cases import load_problem

        try:
            self.problem = load_problem(self.case, **self.options)
        except Exception as error:  # user code may raise anything; the report names it
            self.problem_error = f"{type(error).__name__}: {error}"

    # --- derived values ------------------------------------------------------------------------

    def flat(self, which: str) -> np.ndarray | None:
        """The flat initial or optimized design, from the run's files (else the loaded case)."""
        if which == "optimized":
            # `entries` (by name, in flat order) is what assay reads; `flat` in older files.
            entries = (self.design or {}).get("entries")
            values: Any = list(entries.values()) if isinstance(entries, dict) else None
            if values is None:
                values = (self.design or {}).get("flat")
        else:
            values = (self.design or {}).get("initial_flat")
            if values is None:
                values = ((self.optimize or {}).get("settings") or {}).get("initial_design")
            if values is None and self.problem is not None:
                values = np.asarray(self.problem.flatten(self.problem.design), dtype=np.float64)
        if values is None:
            return None
        try:
            return np.asarray(values, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            return None

    def parameter_names(self, size: int) -> list[str]:
        """One label per flat design entry, by its name (`DesignProblem.entry_names`): the
        names summary.json saved, else design.json's `entries`, else the loaded case's; for
        files of older versions, the paths in design.json's tree, else the flat positions."""
        saved = (self.summary or {}).get("design_names")
        if isinstance(saved, list) and len(saved) == size:
            return [str(name) for name in saved]
        entries = (self.design or {}).get("entries")
        if isinstance(entries, dict) and len(entries) == size:
            return [str(name) for name in entries]
        if self.problem is not None and self.problem.size == size:
            return list(self.problem.entry_names)
        names = list(_json_names((self.design or {}).get("design"), ""))
        if len(names) == size:
            return names
        return [f"theta[{i}]" for i in range(size)]

    def bounds(self, size: int) -> tuple[np.ndarray, np.ndarray] | None:
        if self.problem is None or self.problem.size != size:
            return None
        lower, upper = self.problem.flat_bounds()
        return np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)


def _read_text(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None


def _json_names(value: Any, path: str) -> Iterable[str]:
    """Names of the numbers in a JSON design tree, in `ravel_pytree` order (dict keys sorted),
    as `DesignProblem.entry_names` names them: `gains[1]`, `planner.w[0,2]`, `theta[3]` (a
    rectangular list of numbers is read as one array).

    Example:
        >>> list(_json_names({"gains": [1.0, 2.0], "kd": 0.5, "w": [[1.0], [2.0]]}, ""))
        ['gains[0]', 'gains[1]', 'kd', 'w[0,0]', 'w[1,0]']
    """
    if isinstance(value, Mapping):
        for key in sorted(value):
            yield from _json_names(value[key], f"{path}.{key}" if path else str(key))
        return
    base = path or "theta"
    if not isinstance(value, list):
        yield base
        return
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):  # not rectangular, or holds dicts: a list of subtrees
        for index, item in enumerate(value):
            yield from _json_names(item, f"{base}[{index}]")
        return
    for position in np.ndindex(*array.shape):
        yield f"{base}[{','.join(str(i) for i in position)}]"


# --- formatting ---------------------------------------------------------------------------------


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _num(value: Any) -> str:
    """A number as the certificate writes it (`certificate._number`: 3 significant digits,
    "infinite"), a count with thousands separators, n/a for none, yes/no for a flag."""
    from assay.certify.certificate import _number

    if value is None:
        return "n/a"
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, int | np.integer):
        return f"{int(value):,}"
    try:
        x = float(value)
    except (TypeError, ValueError):
        return str(value)
    return "NaN" if math.isnan(x) else _number(x)


def _compact(value: Any) -> str:
    """A JSON value as short text, its numbers through `_num` (integers without separators:
    key data and indices)."""
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k}: {_compact(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_compact(v) for v in value) + "]"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, int | np.integer) and not isinstance(value, bool):
        return str(int(value))
    return _num(value)


def _cell(value: Any) -> str:
    if isinstance(value, int | float | np.number) and not isinstance(value, bool):
        return f'<td class="num">{_e(_num(value))}</td>'
    if value is None or isinstance(value, bool):
        return f"<td>{_e(_num(value))}</td>"
    if isinstance(value, _Raw):
        return f"<td>{value.html}</td>"
    if isinstance(value, list | tuple | dict):
        return f"<td><code>{_e(_compact(value))}</code></td>"
    return f"<td>{_e(value)}</td>"


class _Raw:
    """HTML built here (already escaped), to put in a table cell as it is."""

    def __init__(self, markup: str) -> None:
        self.html = markup


def _table(header: Sequence[str], rows: Iterable[Sequence[Any]], caption: str | None = None) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(_cell(v) for v in row) + "</tr>" for row in rows)
    cap = f"<caption>{_e(caption)}</caption>" if caption else ""
    return (
        f'<div class="table-wrap"><table>{cap}<thead><tr>{head}</tr></thead>'
        f"<tbody>{body}</tbody></table></div>"
    )


def _pairs(rows: Iterable[tuple[str, Any]]) -> str:
    body = "".join(f'<tr><th scope="row">{_e(k)}</th>{_cell(v)}</tr>' for k, v in rows)
    return f'<div class="table-wrap"><table class="pairs"><tbody>{body}</tbody></table></div>'


def _note(text: str, kind: str = "note") -> str:
    return f'<p class="{kind}">{_e(text)}</p>'


def _png(data: bytes, alt: str) -> str:
    encoded = base64.b64encode(data).decode("ascii")
    return f'<img src="data:image/png;base64,{encoded}" alt="{_e(alt)}">'


def _figure_png(figure: Any) -> bytes:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    return buffer.getvalue()


def _figure(data: bytes, caption: str) -> str:
    return f"<figure>{_png(data, caption)}<figcaption>{_e(caption)}</figcaption></figure>"


# --- sections -----------------------------------------------------------------------------------


def _summary_section(run: _Run) -> str:
    parts = [f"<p>Case <code>{_e(run.case)}</code>"]
    if run.options:
        parts.append(f" with options <code>{_e(json.dumps(run.options))}</code>")
    parts.append(".</p>")
    parts = ["".join(parts)]
    summary = run.summary or {}
    if summary:
        rows = []
        for label in ("initial", "optimized"):
            values = summary.get(label) or {}
            rows.append((label, values.get("mean"), values.get("variance"), values.get("bound")))
        metric = summary.get("metric", "cost")
        parts.append(
            _table(
                ["design", "mean cost", "variance of the cost", f"certified bound on {metric}"],
                rows,
            )
        )
        if summary.get("improvement") is not None:
            parts.append(
                f"<p>The optimized design's bound is {_e(_num(summary['improvement']))} times "
                "lower than the initial design's.</p>"
            )
    for label, certificate in run.certificates.items():
        parts.append(f'<p class="statement"><b>{_e(label)}:</b> {_e(certificate.statement)}</p>')
    if not run.certificates:
        parts.append(_note("This run has no certificates (it was an optimization only)."))
    parts.extend(_note(note, "warning") for note in run.notes)
    return "\n".join(parts)


def _problem_section(run: _Run) -> str:
    parts = []
    problem = run.problem
    if problem is None:
        parts.append(
            _note(
                f"The case {run.case!r} could not be loaded ({run.problem_error}), so bounds, "
                "distributions and functions are not shown; the design below is from "
                "design.json."
            )
        )
    else:
        parts.append(
            f"<p>Problem <code>{_e(problem.name)}</code>: {problem.size} design "
            f"parameter{'s' if problem.size != 1 else ''}, {len(problem.exogenous)} exogenous "
            "parameters.</p>"
        )
        parts.append(
            _pairs(
                [
                    ("simulator", _Raw(f"<code>{_e(_function_name(problem.simulate))}</code>")),
                    ("cost", _Raw(f"<code>{_e(_function_name(problem.cost))}</code>")),
                    *[
                        (f"metric {name}", _Raw(f"<code>{_e(_function_name(function))}</code>"))
                        for name, function in (problem.metrics or {}).items()
                    ],
                    (
                        "constraints",
                        "none"
                        if problem.constraints is None
                        else _Raw(f"<code>{_e(_function_name(problem.constraints))}</code>"),
                    ),
                ]
            )
        )
    flat = run.flat("optimized")
    if flat is None:
        flat = run.flat("initial")
    if flat is not None:
        names = run.parameter_names(flat.size)
        bounds = run.bounds(flat.size)
        rows = [
            (
                _Raw(f"<code>{_e(name)}</code>"),
                None if bounds is None else float(bounds[0][i]),
                None if bounds is None else float(bounds[1][i]),
            )
            for i, name in enumerate(names)
        ]
        parts.append(_table(["design parameter", "lower bound", "upper bound"], rows))
    if problem is not None:
        exogenous: list[tuple[Any, ...]] = []
        for name in sorted(problem.exogenous):
            distribution = problem.exogenous[name]
            shape = (*distribution.batch_shape, *distribution.event_shape)
            frozen = name in problem.frozen
            exogenous.append(
                (
                    _Raw(f"<code>{_e(name)}</code>"),
                    type(distribution).__name__,
                    _distribution_text(distribution),
                    "scalar" if not shape else " × ".join(str(n) for n in shape),
                    "frozen" if frozen else "random",
                )
            )
        parts.append(
            _table(
                ["exogenous parameter", "distribution", "parameters", "shape", "drawn"], exogenous
            )
        )
    return "\n".join(parts)


def _function_name(function: Any) -> str:
    module = getattr(function, "__module__", None) or ""
    name = getattr(function, "__qualname__", None) or type(function).__name__
    if module.startswith("assay_user_problem_"):
        module = "problem file"
    return f"{module}.{name}" if module else name


def _distribution_text(distribution: Any) -> str:
    """A short description of a numpyro distribution's parameters (through wrappers)."""
    inner = distribution
    for _ in range(4):  # Independent and ExpandedDistribution wrap a base distribution
        base = getattr(inner, "base_dist", None)
        if base is None:
            break
        inner = base
    parts = []
    for name in sorted(getattr(inner, "arg_constraints", {}) or {}):
        value = getattr(inner, name, None)
        if value is None:
            continue
        array = np.asarray(value)
        if array.size == 1:
            parts.append(f"{name}={_num(array.item())}")
        elif array.size <= 6 and np.ndim(array) == 1:
            parts.append(f"{name}=[{', '.join(_num(v) for v in array.tolist())}]")
        elif np.all(array == array.flat[0]):
            parts.append(f"{name}={_num(array.flat[0])} (all)")
        else:
            parts.append(f"{name}: array of shape {array.shape}")
    prefix = "" if inner is distribution else f"{type(inner).__name__}: "
    return prefix + (", ".join(parts) if parts else "—")


def _optimization_section(run: _Run) -> str:
    parts = []
    record = run.optimize
    if record is None:
        return _note("No optimize.json in this run directory.")
    initial, optimized = record.get("initial") or {}, record.get("optimized") or {}
    risk = record.get("risk")
    # The summary's table already gives the mean and variance of each design.
    columns = [("objective", f"objective: {risk}" if risk else "objective")]
    if not all(k in ((run.summary or {}).get("optimized") or {}) for k in ("mean", "variance")):
        columns += [("mean", "mean cost"), ("variance", "variance")]
    terms = [name for name in optimized.get("terms") or {} if name not in ("mean", "variance")]
    rows = [
        (label, *(values.get(key) for key, _ in columns), *_terms(values, terms))
        for label, values in (("initial", initial), ("optimized", optimized))
    ]
    held_out = record.get("held_out")
    if isinstance(held_out, Mapping):
        for label in ("initial", "optimized"):
            values = held_out.get(label) or {}
            rows.append(
                (
                    f"{label}, held out",
                    *(values.get(key) for key, _ in columns),
                    *(values.get(name) for name in terms),
                )
            )
    caption = (
        "The risk minimized and its terms on the optimization's sample set and, for a risk "
        "with a tail, on a held-out sample set of the same size: a tail much lower in sample "
        "than held out has fitted the sample set."
        if held_out
        else None
    )
    parts.append(_table(["", *(title for _, title in columns), *terms], rows, caption=caption))
    timings = record.get("timings") or {}
    settings = dict(record.get("settings") or {})
    for shown in ("initial_design", "key", "method", "gradient"):  # shown above or elsewhere
        settings.pop(shown, None)
    parts.append(
        _pairs(
            [
                ("method", record.get("method")),
                ("gradient", record.get("gradient")),
                ("status", record.get("status")),
                ("message", record.get("message")),
                ("iterations", record.get("iterations")),
                ("evaluations", record.get("evaluations")),
                ("compile time, s", timings.get("compile")),
                ("optimization time, s (compiling included)", timings.get("optimize")),
                *[(f"setting: {k}", v) for k, v in settings.items()],
            ]
        )
    )
    if run.history is not None:
        if run.history["iteration"].size:
            parts.append(
                _figure(
                    _history_png(run.history, initial, risk),
                    "objective, mean and variance of the cost against iteration "
                    "(iteration 0 is the initial design)",
                )
            )
        else:
            parts.append(_note("history.csv has no iterations."))
    return "\n".join(parts)


_CANDIDATE_ENTRIES_SHOWN = 6
"""The design entries a candidate's row names; a larger design's row ends with its size."""


def _candidates_section(run: _Run) -> str:
    """The optima screened by a certificate each (`assay run --candidates`), the winner marked."""
    candidates = (run.summary or {}).get("candidates") or []
    metric = (run.summary or {}).get("metric", "cost")
    rows = []
    for candidate in candidates:
        flat = np.asarray(candidate.get("design") or [], dtype=np.float64).ravel()
        names = run.parameter_names(flat.size)
        shown = ", ".join(
            f"{name} = {_num(float(value))}"
            for name, value in list(zip(names, flat, strict=True))[:_CANDIDATE_ENTRIES_SHOWN]
        )
        if flat.size > _CANDIDATE_ENTRIES_SHOWN:
            shown += f", … ({flat.size} entries)"
        rows.append(
            (
                candidate.get("start"),
                _Raw(f"<code>{_e(shown)}</code>"),
                candidate.get("status"),
                candidate.get("objective"),
                candidate.get("mean"),
                candidate.get("variance"),
                candidate.get("bound"),
                _Raw("<b>winner</b>") if candidate.get("winner") else "",
            )
        )
    first = candidates[0]
    caption = (
        f"The best distinct optima of the starts by objective, each certified with a screening "
        f"certificate of {first.get('blocks')} blocks of {first.get('block_size')} runs (no "
        "held-out blocks) on draws of their own; the lowest screened bound is the optimized "
        "design, certified in full below."
    )
    header = [
        "start",
        "design",
        "status",
        "objective",
        "mean cost",
        "variance",
        f"screened bound on {metric}",
        "",
    ]
    return _table(header, rows, caption=caption)


def _terms(values: Mapping[str, Any], names: list[str]) -> list[Any]:
    """The values of the risk terms `names` in an optimize.json entry (None where absent)."""
    terms = values.get("terms") or {}
    return [terms.get(name) for name in names]


def _history_png(
    history: Mapping[str, np.ndarray], initial: Mapping[str, Any], risk: str | None
) -> bytes:
    from matplotlib.figure import Figure

    iterations = history["iteration"]
    series = {name: history[name] for name in ("objective", "mean", "variance")}
    if all(initial.get(name) is not None for name in series):
        iterations = np.concatenate([[0.0], iterations])
        series = {
            name: np.concatenate([[float(initial[name])], values])
            for name, values in series.items()
        }
    figure = Figure(figsize=(7.0, 4.8), layout="constrained")
    top, bottom = figure.subplots(2, 1, sharex=True)
    top.plot(
        iterations,
        series["objective"],
        marker="o",
        label=f"objective ({risk or 'mean + λ variance'})",
    )
    top.plot(iterations, series["mean"], marker=".", linestyle="--", label="mean cost")
    top.set_ylabel("cost")
    top.legend(loc="upper right", fontsize="small")
    bottom.plot(iterations, series["variance"], marker=".", color="tab:green")
    if np.all(series["variance"] > 0):
        bottom.set_yscale("log")
    bottom.set_ylabel("variance of the cost")
    bottom.set_xlabel("iteration")
    return _figure_png(figure)


def _designs_section(run: _Run) -> str:
    initial, optimized = run.flat("initial"), run.flat("optimized")
    if initial is None and optimized is None:
        return _note("No design was saved in this run directory.")
    size = (optimized if optimized is not None else initial).size  # type: ignore[union-attr]
    if initial is not None and initial.size != size:
        return _note(
            f"The initial design has {initial.size} values but the optimized one {size}; "
            "they are not shown side by side."
        )
    names = run.parameter_names(size)
    bounds = run.bounds(size)
    rows = []
    for i, name in enumerate(names):
        start = None if initial is None else float(initial[i])
        end = None if optimized is None else float(optimized[i])
        change = None if start is None or end is None else end - start
        remark = ""
        if bounds is not None and end is not None:
            if end <= bounds[0][i]:
                remark = "at its lower bound"
            elif end >= bounds[1][i]:
                remark = "at its upper bound"
        rows.append((_Raw(f"<code>{_e(name)}</code>"), start, end, change, remark))
    parts = [_table(["design parameter", "initial", "optimized", "change", "note"], rows)]
    if initial is None:
        parts.append(_note("The initial design was not saved and the case could not be loaded."))
    sha = (run.design or {}).get("sha256")
    certified = {c.provenance.get("design_hash") for c in run.certificates.values()}
    if sha and sha not in certified:  # else the provenance table gives it
        parts.append(f"<p>Optimized design sha256: <code>{_e(sha)}</code></p>")
    return "\n".join(parts)


def _figures_section(run: _Run) -> str:
    folder = run.folder / "figures"
    pictures = sorted(folder.glob("*.png")) if folder.is_dir() else []
    if "sensitivity" in run.certificates:  # its certificate below draws the same CDF
        pictures = [p for p in pictures if p.name != "sensitivity-cdf.png"]
    if not pictures:
        return _note("No figures were saved (figures/*.png).")
    return (
        '<div class="gallery">'
        + "".join(_figure(picture.read_bytes(), picture.name) for picture in pictures)
        + "</div>"
    )


def _certificates_section(run: _Run) -> str:
    if not run.certificates:
        return _note("No certificate-*.json in this run directory.")
    return "\n".join(
        _certificate_block(run, label, certificate)
        for label, certificate in run.certificates.items()
    )


def _certificate_block(run: _Run, label: str, certificate: Any) -> str:
    parts = [f'<article class="certificate" id="certificate-{_e(label)}">']
    parts.append(f"<h3>{_e(label)} ({_e(certificate.kind)}, metric {_e(certificate.metric)})</h3>")
    parts.append(f'<p class="statement">{_e(certificate.statement)}</p>')
    rows: list[tuple[str, Any]] = []  # the heading gives the kind and the metric
    if certificate.vary is not None:
        rows.append(("varied exogenous names", ", ".join(certificate.vary)))
    rows += [
        ("fitted blocks × block size", f"{certificate.blocks:,} × {certificate.block_size:,}"),
        ("held-out blocks", certificate.holdout),
        ("simulations", certificate.simulations),
        ("failed simulations", certificate.failures),
        ("content", certificate.content),
        ("confidence", certificate.confidence),
    ]
    fit = certificate.fit
    if fit is not None:
        rows += [
            (f"GEV fit ({fit.method}): μ", f"{_num(fit.mu)} (se {_num(fit.se_mu)})"),
            ("σ", f"{_num(fit.sigma)} (se {_num(fit.se_sigma)})"),
            ("ξ", f"{_num(fit.xi)} (se {_num(fit.se_xi)})"),
            ("P(ξ < 0)", certificate.prob_bounded),
        ]
    parts.append(_pairs(rows))
    parts.append(_table(["bound", "value", "what the number is"], _bound_rows(certificate)))
    if certificate.exceedances is not None:
        units = "pairs" if certificate.kind == "sensitivity" else "runs"
        parts.append(
            _pairs([("runs above the threshold", certificate.exceedances.sentence(units))])
        )
    parts.append(
        '<div class="gallery">'
        + _figure(_certificate_png(certificate), f"CDF of the {label} block maxima")
        + _figure(
            _histogram_png(certificate),
            f"histogram of the {label} block maxima, with the fitted GEV density and the "
            "stated bound",
        )
        + "</div>"
    )
    parts.extend(_worst_runs(run, label, certificate))
    parts.append("<h4>Fit diagnostics</h4>")
    if fit is None:
        parts.append(_note("No GEV was fitted (failed simulations make every bound infinite)."))
    else:
        if fit.warnings:
            parts.append(
                '<ul class="warnings">'
                + "".join(f"<li>{_e(w)}</li>" for w in fit.warnings)
                + "</ul>"
            )
        else:
            parts.append("<p>The fit raised no warnings.</p>")
        if fit.diagnostics:
            parts.append(_pairs(sorted(fit.diagnostics.items())))
        parts.extend(_checks(certificate))
    parts.append("<h4>Soundness on held-out blocks</h4>")
    soundness = certificate.soundness
    if soundness is None:
        parts.append(_note("No held-out blocks, so no KS soundness tests."))
    else:
        rows_ks = [
            (
                row.name,
                row.null_hypothesis,
                row.statistic,
                row.p_value,
                _Raw(
                    f'<span class="{"rejected" if row.rejected else "kept"}">'
                    f"{'rejected' if row.rejected else 'not rejected'}</span>"
                ),
                row.conclusion,
            )
            for row in soundness.rows
        ]
        parts.append(
            _table(
                ["test", "null hypothesis", "KS statistic", "p-value", "H0", "conclusion"],
                rows_ks,
                caption=(
                    f"One-sided KS tests on {soundness.n_holdout} held-out block maxima at "
                    f"α = {_num(soundness.alpha)}; a rejection is evidence of a problem."
                ),
            )
        )
    parts.append("</article>")
    return "\n".join(parts)


def _checks(certificate: Any) -> list[str]:
    """The GEV diagnostic plots, the Anderson-Darling and block-size checks, and the
    threshold model, from the certificate's `diagnostics` data."""
    from assay.certify.diagnostics import ADTest, GEVDiagnostics, Stability
    from assay.certify.pot import POTFit
    from assay.report.diagnostic_figures import plot_diagnostics
    from assay.report.pot_figures import plot_pot_tail, plot_threshold_stability

    checks = certificate.diagnostics or {}
    parts = []
    gev = checks.get("gev")
    if gev and "error" not in gev:
        diagnostics = GEVDiagnostics.from_dict(gev)
        parts.append(
            _figure(
                _figure_png(plot_diagnostics(diagnostics)),
                "GEV diagnostics: probability, quantile and return-level plots with simulated "
                f"{_num(100 * diagnostics.band)}% bands, and the profile likelihood of the bound",
            )
        )
    rows: list[tuple[str, Any]] = []
    if "anderson_darling" in checks:
        test = ADTest.from_dict(checks["anderson_darling"])
        rows.append(("Anderson-Darling on held-out blocks", test.conclusion))
    if "block_size_stability" in checks:
        stability = Stability.from_dict(checks["block_size_stability"])
        rows.append(
            (
                "block-size stability (pairs of blocks merged)",
                "stable" if stability.stable else " ".join(stability.warnings),
            )
        )
    pot = checks.get("pot")
    if pot and "error" not in pot:
        fit = POTFit.from_dict(pot["fit"])
        rows.append(  # its bound is the table's pot rule row
            (
                "threshold model",
                f"{fit.exceedances:,} runs above u = {_num(fit.threshold)}; GPD ξ = "
                f"{_num(fit.xi)}; its bound is the pot rule's, by {pot['bound']['method']}",
            )
        )
        parts.append(
            '<div class="gallery">'
            + _figure(_figure_png(plot_threshold_stability(fit)), "threshold stability")
            + _figure(_figure_png(plot_pot_tail(fit)), "exceedances against the fitted GPD")
            + "</div>"
        )
    elif pot:
        rows.append(("threshold model", pot["error"]))
    if rows:
        parts.insert(0, _pairs(rows))
    return parts


def _bound_rows(certificate: Any) -> list[tuple[str, Any, str]]:
    """`Certificate.bound_rows()` (each rule's number with the registry's line saying what it
    is); the stated rule's line also says which number it stated here and why."""
    from assay.certify.rules import STATED_RULE

    rows = []
    stated = f"bound, {STATED_RULE} rule (stated)"
    for name, value, meaning in certificate.bound_rows():
        if name == stated and certificate.stated is not None:
            meaning = f"{meaning}. Here: {certificate.stated.reason}"
        rows.append((name, value, meaning))
    return rows


def _certificate_png(certificate: Any) -> bytes:
    from assay.report.figures import plot_certificate_cdf

    return _figure_png(plot_certificate_cdf(certificate))


def _histogram_png(certificate: Any) -> bytes:
    from assay.report.figures import plot_certificate_histogram

    return _figure_png(plot_certificate_histogram(certificate))


_SHOWN_VALUES = 4
"""An exogenous name with at most this many values per run is shown value by value in the
worst-runs table; a longer one by its root mean square and largest magnitude."""


def _worst_runs(run: _Run, label: str, certificate: Any) -> list[str]:
    """The worst runs' table and figures (from worst_runs.json and worst_runs/*.png)."""
    from assay.certify.worst import WorstRuns

    parts = ["<h4>Worst runs</h4>"]
    record = (run.worst or {}).get(label) if isinstance(run.worst, Mapping) else None
    if not isinstance(record, Mapping):
        parts.append(_note("worst_runs.json has no worst runs of this certificate."))
        return parts
    if "error" in record:
        parts.append(_note(f"The worst runs were not found: {record['error']}", "warning"))
        return parts
    try:
        worst = WorstRuns.from_dict(record)
    except (KeyError, TypeError, ValueError) as error:
        parts.append(_note(f"worst_runs.json could not be read for {label}: {error}", "warning"))
        return parts
    parts.append(_worst_table(worst))
    pictures = []
    for rank, name in enumerate(record.get("figures") or [], start=1):
        path = run.folder / "worst_runs" / Path(str(name)).name
        if rank <= worst.count and path.is_file():
            index = rank - 1
            pictures.append(
                _figure(
                    path.read_bytes(),
                    f"worst run {rank}: block {worst.blocks[index]}, run "
                    f"{worst.runs[index]}, {worst.metric} = {_num(worst.values[index])}",
                )
            )
    if pictures:
        parts.append('<div class="gallery">' + "".join(pictures) + "</div>")
    return parts


def _draw_columns(values: np.ndarray) -> tuple[list[str], Any]:
    """Sub-column titles for one name's draws (axis 0: one entry per table row) and a function
    from one row's draws to its cells: each value, or the root mean square and largest
    magnitude of more than `_SHOWN_VALUES` values."""
    shape = values.shape[1:]
    if int(np.prod(shape)) <= _SHOWN_VALUES:
        titles = [f"[{','.join(map(str, i))}]" for i in np.ndindex(*shape)] if shape else []
        return titles, lambda row: [float(x) for x in np.ravel(row)]
    return ["rms", "max |·|"], lambda row: [
        float(np.sqrt(np.mean(np.square(row)))),
        float(np.max(np.abs(row))),
    ]


def _spanned(value: Any, rows: int) -> str:
    """`_cell(value)` spanning `rows` table rows."""
    return _cell(value).replace("<td", f'<td rowspan="{rows}"', 1) if rows > 1 else _cell(value)


def _worst_table(worst: Any) -> str:
    """One row per worst run (two per worst pair: φ1 and φ2): its block, its index there, its
    value, and its draws with each exogenous name a group of columns."""
    pairs = worst.kind == "sensitivity"
    per = 2 if pairs else 1
    names = sorted(worst.vary or ()) if pairs else sorted(worst.exogenous)
    draws = {}
    for name in names:
        values = np.asarray(worst.exogenous[name], dtype=np.float64)
        draws[name] = values.reshape(worst.count * per, *values.shape[per:])
    columns = {name: _draw_columns(draws[name]) for name in names}
    fixed = ["rank", "block", "pair in block" if pairs else "run in block"]
    fixed.append("slope" if pairs else worst.metric)
    if pairs:
        fixed += ["run", worst.metric]
    split = any(titles for titles, _ in columns.values())
    span = ' rowspan="2"' if split else ""
    top = [f"<th{span}>{_e(title)}</th>" for title in fixed]
    for name in names:
        titles = columns[name][0]
        attributes = f' colspan="{len(titles)}"' if titles else span
        top.append(f"<th{attributes}><code>{_e(name)}</code></th>")
    head = "<tr>" + "".join(top) + "</tr>"
    if split:
        head += (
            "<tr>" + "".join(f"<th>{_e(t)}</th>" for n in names for t in columns[n][0]) + "</tr>"
        )
    body = []
    for i in range(worst.count):
        where = [i + 1, int(worst.blocks[i]), int(worst.runs[i]), float(worst.values[i])]
        for j in range(per):
            cells = [_spanned(value, per) for value in where] if j == 0 else []
            if pairs:
                cells.append(_cell(f"φ{j + 1}: draw {int(worst.runs[i]) + j * worst.block_size}"))
                cells.append(_cell(float(worst.pair_values[i, j])))
            for name in names:
                cells.extend(_cell(value) for value in columns[name][1](draws[name][i * per + j]))
            body.append("<tr>" + "".join(cells) + "</tr>")
    what = "pairs of runs" if pairs else "runs"
    caption = (
        f"The {what} that made the {worst.count} largest block maxima, worst first, each "
        "simulated again (block b draws from fold_in(key, b)) and checked to give the stored "
        f"maximum. A name with more than {_SHOWN_VALUES} values per run shows their root mean "
        "square and largest magnitude; worst_runs.json has every draw."
    )
    if pairs:
        caption += " Only the varied names are shown; the others are held at their nominal values."
    return (
        f'<div class="table-wrap"><table><caption>{_e(caption)}</caption>'
        f"<thead>{head}</thead><tbody>{''.join(body)}</tbody></table></div>"
    )


def _ablation_section(ablation: Any) -> str:
    rows = ablation.get("rows") if isinstance(ablation, Mapping) else None
    if not isinstance(rows, list) or not rows:
        return _note("ablation.json holds no rows.")
    columns = [
        ("run", "run"),
        ("gradient", "gradient"),
        ("risk", "risk"),
        ("variance_weight", "λ"),
        ("mean", "mean cost"),
        ("variance", "variance"),
        ("wall_time", "wall time, s"),
        ("evaluations", "evaluations"),
        ("iterations", "iterations"),
        ("status", "status"),
    ]
    return _table(
        [title for _, title in columns],
        [
            [row.get(key) if isinstance(row, Mapping) else None for key, _ in columns]
            for row in rows
        ],
        caption="The same sample set re-solved with finite differences and with the mean "
        "alone (λ = 0).",
    )


def _provenance_section(run: _Run) -> str:
    parts = []
    summary = run.summary or {}
    optimize = run.optimize or {}
    # The run's settings are in config.toml, shown below whole.
    rows: list[tuple[str, Any]] = [
        ("optimization written (UTC)", (optimize.get("provenance") or {}).get("time")),
        ("run finished (UTC)", (summary.get("provenance") or {}).get("time")),
    ]
    in_optimization = set(optimize.get("timings") or {})  # the Optimization section has them
    for stage, seconds in (summary.get("timings") or {}).items():
        if stage not in in_optimization:
            rows.append((f"time: {stage}, s", seconds))
    versions = (summary.get("provenance") or {}).get("versions") or (
        optimize.get("provenance") or {}
    ).get("versions")
    for package, version in (versions or {}).items():
        rows.append((f"version: {package}", version))
    parts.append(_pairs([(k, v) for k, v in rows if v is not None]))
    if run.certificates:
        header = [
            "certificate",
            "design sha256",
            "key data",
            "devices",
            "executor",
            "UTC",
            "time, s",
        ]
        body = []
        for label, certificate in run.certificates.items():
            prov = certificate.provenance
            body.append(
                (
                    label,
                    _Raw(f'<code class="hash">{_e(prov.get("design_hash", "n/a"))}</code>'),
                    prov.get("key_data"),
                    prov.get("devices"),
                    prov.get("executor"),
                    prov.get("utc"),
                    (prov.get("timings") or {}).get("total_s"),
                )
            )
        parts.append(_table(header, body))
    if run.config_text is not None:
        parts.append("<h3>config.toml</h3>")
        parts.append(f"<pre>{_e(run.config_text)}</pre>")
    return "\n".join(parts)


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
