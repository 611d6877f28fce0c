"""What the `assay` command prints: aligned text tables and the rows it shows of a result.

`table` lays out rows; the others make the rows of an optimization (`objective_rows`), a
design (`print_design`), a run's candidates (`print_candidates`) and a coverage battery
(`battery_table`, the Markdown table docs/soundness.md shows), and say what an interrupted
study kept (`interrupted`).
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "DESIGN_ROWS_SHOWN",
    "battery_table",
    "interrupted",
    "objective_rows",
    "print_candidates",
    "print_design",
    "table",
]


def table(rows: Sequence[Sequence[Any]], header: Sequence[str] | None = None) -> str:
    """A plain text table with aligned columns; floats to 6 significant digits.

    Example:
        >>> print(table([("mean", 1 / 3), ("variance", 2.0)], ("", "value")))
                  value
        --------  --------
        mean      0.333333
        variance  2
    """

    def cell(value: Any) -> str:
        if isinstance(value, float):
            return f"{value:.6g}"
        return str(value)

    lines = [[cell(v) for v in row] for row in ([header] if header else []) + list(rows)]
    widths = [max(len(line[i]) for line in lines) for i in range(len(lines[0]))]
    text = ["  ".join(v.ljust(w) for v, w in zip(line, widths, strict=True)) for line in lines]
    if header:
        text.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(line.rstrip() for line in text)


def bound_level(content: float, confidence: float) -> str:
    """How a bound of this content and confidence is named in a table row.

    Example:
        >>> bound_level(0.97, 0.97), bound_level(0.9, 0.95)
        ('97%', '90%-content 95%-confidence')
    """
    if content == confidence:
        return f"{100 * content:.4g}%"
    return f"{100 * content:.4g}%-content {100 * confidence:.4g}%-confidence"


def objective_rows(result: Any) -> list[tuple[Any, ...]]:
    """The objective, the cost's mean and variance and each other risk term, initial and
    optimized; for a risk with a tail, the objective and each term on the held-out set too.

    Example:
        >>> result = assay.optimize(toy_problem, key=jax.random.key(0), samples=8)
        >>> [row[0] for row in objective_rows(result)]
        ['objective: mean + 0.1*variance', 'mean cost', 'variance']
    """
    rows: list[tuple[Any, ...]] = [
        (f"objective: {result.risk}", result.initial_objective, result.objective),
        ("mean cost", result.initial_mean, result.mean),
        ("variance", result.initial_variance, result.variance),
    ]
    for name, value in result.terms.items():
        if name not in ("mean", "variance"):
            rows.append((name, result.initial_terms[name], value))
    if result.held_out is not None:
        initial, optimized = result.held_out["initial"], result.held_out["optimized"]
        rows.extend((f"{name}, held out", initial[name], optimized[name]) for name in optimized)
    return rows


DESIGN_ROWS_SHOWN = 20
"""The design entries `optimize` and `run` list; a larger design (a planner's weights) is in
its design.json, and the entries that ended at a bound are named whatever their number."""


def print_design(problem: Any, initial: Any, optimized: Any, out: Path) -> None:
    """Print the design by its entries' names, initial and optimized, flagging those at a bound.

    Example:
        >>> print_design(toy_problem, jnp.array([1.0]), jnp.array([2.0]), tmp_path)
        entry     initial  optimized  lower  upper  at bound
        --------  -------  ---------  -----  -----  --------
        theta[0]  1        2          -inf   inf
    """
    from assay.progress import DESIGN_HEADER, bound_note, design_rows

    rows = design_rows(problem, initial, optimized)
    print(table(rows[:DESIGN_ROWS_SHOWN], DESIGN_HEADER))
    if len(rows) > DESIGN_ROWS_SHOWN:
        print(f"... and {len(rows) - DESIGN_ROWS_SHOWN} more entries, all in {out}/design.json")
    note = bound_note(problem, optimized)
    if note is not None:
        print(note)


def print_candidates(candidates: list[dict[str, Any]], metric: str) -> None:
    """Print the screened candidates of a run (summary.json's), best objective first, the
    winner marked.

    Example:
        >>> print_candidates([dict(start=0, objective=1.0, mean=1.0, variance=0.1, bound=2.0,
        ...     winner=True, blocks=200, block_size=100)], "cost")
        candidates, by the stated bound on cost of a screening certificate each:
        start  objective  mean cost  variance  screened bound (200 blocks of 100)
        -----  ---------  ---------  --------  ----------------------------------  ------
        0      1          1          0.1       2                                   winner
    """
    first = candidates[0]
    screen = f"screened bound ({first['blocks']} blocks of {first['block_size']})"
    rows = [
        (
            candidate["start"],
            candidate["objective"],
            candidate["mean"],
            candidate["variance"],
            candidate["bound"],
            "winner" if candidate["winner"] else "",
        )
        for candidate in candidates
    ]
    print(f"candidates, by the stated bound on {metric} of a screening certificate each:")
    print(table(rows, ("start", "objective", "mean cost", "variance", screen, "")))


def battery_table(cells: Mapping[str, Any]) -> str:
    """The battery as a Markdown table, one row a cell (what docs/soundness.md shows); for a
    battery with the threshold model, the two methods side by side.

    Example:
        >>> battery_table({}).splitlines()[1]  # no cells: the header alone
        '|---|---|---|---|---|---|---|---|'
    """
    if cells and all(cell.pot is not None for cell in cells.values()):
        return _pot_battery_table(cells)
    lines = [
        "| parent | ξ | block size | blocks | coverage (95% interval) | median bound / truth "
        "| stated rule: calibrated / order / none | calibrated GEV alone |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for cell in cells.values():
        stated = cell.stated
        used = cell.rules_used
        alone = cell.calibrated
        alone_text = f"{alone.fraction:.3f} of {alone.present}" if alone.present else "n/a"
        lines.append(
            f"| {cell.parent} | {cell.xi:g} | {cell.block_size:,} | {cell.blocks:,} | "
            f"{stated.fraction:.3f} [{stated.ci_low:.3f}, {stated.ci_high:.3f}] | "
            f"{stated.median_ratio:.3f} | {used['calibrated']} / {used['order']} / "
            f"{used['none']} | {alone_text} |"
        )
    return "\n".join(lines)


def _pot_battery_table(cells: Mapping[str, Any]) -> str:
    """The stated bound and the threshold model's bound on the same certificates."""

    def coverage(rule: Any) -> str:
        if not rule.present:
            return "n/a"
        return f"{rule.fraction:.3f} [{rule.ci_low:.3f}, {rule.ci_high:.3f}]"

    lines = [
        "| parent | ξ | block size | blocks | stated: coverage (95% interval) | stated: median "
        "bound / truth | POT: coverage (95% interval) | POT: median bound / truth | POT: "
        "no bound |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for cell in cells.values():
        stated, pot = cell.stated, cell.pot
        lines.append(
            f"| {cell.parent} | {cell.xi:g} | {cell.block_size:,} | {cell.blocks:,} | "
            f"{coverage(stated)} | {stated.median_ratio:.3f} | {coverage(pot)} | "
            f"{pot.median_ratio:.3f} | {pot.absent} |"
        )
    return "\n".join(lines)


def interrupted(out: str | Path | None, items: str) -> int:
    """Say on stderr what an interrupted study kept and how to resume; the exit status for
    Ctrl-C.

    Example:
        >>> interrupted(None, "seeds")
        130
    """
    if out:
        kept = f"finished {items} are kept in {out}; the same command resumes"
    else:
        kept = f"nothing was kept (give --out FILE to keep finished {items})"
    print(f"interrupted; {kept}", file=sys.stderr)
    return 130
