"""The sections of the report page about the run as a whole: summary, problem, optimization,
candidates, designs, the case's figures, ablation and provenance. Each is a function of the
run directory (`_Run`) to HTML.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np

from assay.report._markup import _e, _figure, _figure_png, _note, _num, _pairs, _Raw, _table
from assay.report._run_directory import _Run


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
    variance = series["variance"]
    # Log scale where it can span the values: not over a range of a few rounding errors, which
    # matplotlib cannot lay out on a log axis (a cost whose variance the design does not move).
    if np.all(variance > 0) and np.ptp(np.log(variance)) > 1e-9:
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
