"""How a design's failing draws differ from its prior draws, one panel per exogenous quantity.

`plot_failing_draws` sets the failing draws of a failure-mode search (`assay.falsify`) against
plain prior draws, as densities, so that the names (and the entries of a name) that drive the
failures stand out: their failing draws sit in a tail of the prior, or away from it. A name
with at most `SHOWN_ENTRIES` values per draw gets one panel per value; a longer one (a noise
sequence) gets two, each draw's root mean square and its largest magnitude, as the report's
worst-runs table summarizes it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

__all__ = ["SHOWN_ENTRIES", "draw_quantities", "plot_failing_draws"]

SHOWN_ENTRIES = 4
"""A name with at most this many values per draw is drawn value by value."""

_MOST_PANELS = 24
"""The most panels of one figure (the first quantities, in name order; the title says so)."""


def draw_quantities(draws: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The per-draw quantities that `plot_failing_draws` shows, by label.

    Args:
        draws: each exogenous name's draws, with a leading axis of draws.

    Returns:
        A label (`"x"`, `"x[1]"`, `"rms of noise"`, `"largest |noise|"`) to one value per draw.

    Example:
        >>> quantities = draw_quantities({"a": np.zeros((3, 2)), "noise": np.ones((3, 10))})
        >>> list(quantities)
        ['a[0]', 'a[1]', 'rms of noise', 'largest |noise|']
    """
    quantities: dict[str, np.ndarray] = {}
    for name in sorted(draws):
        values = np.asarray(draws[name], dtype=float)
        flat = values.reshape(values.shape[0], -1)
        if flat.shape[1] == 1:
            quantities[name] = flat[:, 0]
        elif flat.shape[1] <= SHOWN_ENTRIES:
            for entry in range(flat.shape[1]):
                index = np.unravel_index(entry, values.shape[1:])
                quantities[f"{name}[{', '.join(str(int(i)) for i in index)}]"] = flat[:, entry]
        else:
            quantities[f"rms of {name}"] = np.sqrt(np.mean(flat**2, axis=1))
            quantities[f"largest |{name}|"] = np.max(np.abs(flat), axis=1)
    return quantities


def plot_failing_draws(
    prior: Mapping[str, np.ndarray], failing: Mapping[str, np.ndarray], title: str
) -> Figure:
    """Histograms (as densities) of the prior draws and of the failing draws, per quantity.

    Args:
        prior: each varying exogenous name's prior draws (leading axis: draws).
        failing: the same names' failing draws (leading axis: failures, at least one).
        title: the figure's title (the failure, e.g. "max_estimation_error > 0.3").

    Returns:
        The figure; at most 24 panels, in three columns (the title says when quantities are
        left out).

    Raises:
        ValueError: the two sets of draws do not have the same names, or no failing draw.

    Example:
        >>> rng = np.random.default_rng(0)
        >>> figure = plot_failing_draws({"a": rng.normal(size=500)},
        ...                             {"a": rng.normal(2.0, 0.3, size=20)}, "cost > 2")
        >>> len(figure.axes)
        1
    """
    if set(prior) != set(failing):
        raise ValueError(
            f"the prior draws name {sorted(prior)} and the failing draws {sorted(failing)}; "
            "pass the same exogenous names to both"
        )
    before, after = draw_quantities(prior), draw_quantities(failing)
    labels = list(before)[:_MOST_PANELS]
    if not labels or len(next(iter(after.values()))) == 0:
        raise ValueError("no failing draw to show; a figure needs at least one failure")
    columns = min(3, len(labels))
    rows = math.ceil(len(labels) / columns)
    figure = Figure(figsize=(4.0 * columns, 2.8 * rows), layout="constrained")
    for panel, label in enumerate(labels, start=1):
        ax = figure.add_subplot(rows, columns, panel)
        together = np.concatenate([before[label], after[label]])
        finite = together[np.isfinite(together)]
        edges = list(np.histogram_bin_edges(finite if finite.size else [0.0, 1.0], bins=40))
        ax.hist(before[label], bins=edges, density=True, color="0.75", label="prior draws")
        ax.hist(
            after[label],
            bins=edges,
            density=True,
            histtype="step",
            linewidth=1.6,
            color="#a31515",
            label="failing draws",
        )
        ax.set_xlabel(label)
        ax.xaxis.set_major_locator(MaxNLocator(5))
        ax.set_yticks([])
        if panel == 1:
            ax.legend(fontsize=8, frameon=False)
    left = len(before) - len(labels)
    figure.suptitle(title if not left else f"{title} (the first {len(labels)} of {len(before)})")
    return figure
