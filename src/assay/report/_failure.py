"""The report's section "How it fails", from the failure.json and failure/ that `assay run
--falsify T` writes (`assay.run_failure`): the failure rate with its interval, the failure
modes with their representative runs, and the failing draws against the prior.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from assay.report._markup import _e, _figure, _note, _num, _pairs, _table
from assay.report._run_directory import _Run

_MODES_SHOWN = 10
"""The most modes in the section's table (failure/failure_modes.json holds them all)."""


def _failure_section(run: _Run) -> str:
    record = run.failure
    if not isinstance(record, Mapping):
        return _note("failure.json could not be read.", "warning")
    try:
        metric, threshold = str(record["metric"]), float(record["threshold"])
        rate, search = record["probability"], record["search"]
        modes = list(search["modes"])
        rows = [
            (
                "failure rate (crude Monte Carlo)",
                f"{_num(rate['estimate'])}: {rate['failures']} failures in "
                f"{rate['simulations']:,} runs",
            ),
            (
                f"{_num(100 * float(rate['confidence']))}% interval (exact, Clopper-Pearson)",
                f"[{_num(rate['lower'])}, {_num(rate['upper'])}]",
            ),
            (
                "failure-mode search",
                f"{search['method']}, {search['chains']} chains × {search['steps']} steps, "
                f"{search['simulations']:,} simulations: {search['failures']:,} distinct "
                f"failing draws in {len(modes)} modes",
            ),
        ]
        mode_rows = [
            (rank, mode["size"], mode["mass"], mode["value"], mode["log_prior"])
            for rank, mode in enumerate(modes[:_MODES_SHOWN], start=1)
        ]
    except (KeyError, TypeError, ValueError) as error:
        return _note(f"failure.json is incomplete: {error!r}", "warning")
    parts = [
        f"<p>A failure is a run of the optimized design whose {_e(metric)} is above "
        f"{_e(_num(threshold))}.</p>",
        _pairs(rows),
    ]
    if modes:
        shown = "" if len(modes) <= _MODES_SHOWN else f" The first {_MODES_SHOWN} are shown."
        parts.append(
            _table(
                [
                    "mode",
                    "failing draws",
                    "prior mass",
                    f"{metric} of its representative",
                    "log prior density",
                ],
                mode_rows,
                "The modes by decreasing prior mass; each mode's representative is its most "
                f"likely failing draw.{shown}",
            )
        )
    else:
        parts.append(
            _note(
                "The search found no failure: no run above the threshold is likely enough "
                "under the prior for its chains to reach it."
            )
        )
    pictures = []
    for rank, name in enumerate(record.get("mode_figures") or [], start=1):
        path = run.folder / "failure" / Path(str(name)).name
        if path.is_file():
            pictures.append(_figure(path.read_bytes(), f"the representative run of mode {rank}"))
    if pictures:
        parts.append('<div class="gallery">' + "".join(pictures) + "</div>")
    draws: Any = record.get("draws_figure")
    drawn = run.folder / "failure" / Path(str(draws)).name if draws else None
    if drawn is not None and drawn.is_file():
        parts.append(
            _figure(
                drawn.read_bytes(),
                "the failing draws (red) against prior draws (grey), for each exogenous "
                "quantity: a quantity whose failing draws sit in a tail drives the failures",
            )
        )
    return "\n".join(parts)
