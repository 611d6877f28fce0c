"""The worst runs of a certificate on the report page: a table of each run's block, value and
draws, and the figures the case drew of them (worst_runs.json, worst_runs/*.png).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from assay.report._markup import _cell, _e, _figure, _note, _num
from assay.report._run_directory import _Run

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
    challenged = record.get("challenge_figure")
    found = certificate.challenge
    shown = run.folder / "worst_runs" / Path(str(challenged)).name if challenged else None
    if shown is not None and shown.is_file() and found is not None:
        pictures.append(
            _figure(
                shown.read_bytes(),
                f"the run that refutes the end point: {worst.metric} = {_num(found.worst)} "
                f"above {_num(found.threshold)}, found by the {found.method} search",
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
