"""Figures of GEV fit diagnostics: the four panels of evd's ``plot.gev`` / ismev's ``gev.diag``.

Each function draws a `assay.certify.diagnostics.GEVDiagnostics` on a given
`matplotlib.axes.Axes` or on a new `matplotlib.figure.Figure` (no pyplot state, no
``plt.show``) and returns the figure; `plot_diagnostics` draws all four in a 2x2 grid.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from assay.certify.diagnostics import GEVDiagnostics
from assay.report.figures import _axes

__all__ = [
    "plot_diagnostics",
    "plot_probability",
    "plot_profile",
    "plot_quantile",
    "plot_return_level",
]


def _band(ax: Axes, x: np.ndarray, lower: np.ndarray, upper: np.ndarray, label: str) -> None:
    ax.fill_between(x, lower, upper, color="tab:blue", alpha=0.2, linewidth=0.0, label=label)


def _points(ax: Axes, x: np.ndarray, y: np.ndarray) -> None:
    ax.scatter(x, y, s=10, color="black", zorder=3, label="block maxima")


def _check(diag: object) -> None:
    if not isinstance(diag, GEVDiagnostics):
        raise ValueError(f"expected GEVDiagnostics from gev_diagnostics, got {type(diag).__name__}")


def _panel(diag: GEVDiagnostics, ax: Axes | None) -> tuple[Figure, Axes]:
    """The figure and axes a panel draws `diag` on (a new figure without `ax`)."""
    _check(diag)
    return _axes(ax)


def _titles(
    ax: Axes,
    xlabel: str,
    ylabel: str,
    title: str,
    legend: Literal["upper left", "upper center"] = "upper left",
) -> None:
    """A panel's axis labels, title and legend (at `legend`)."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(loc=legend, fontsize="small")


def _pct(level: float) -> str:
    return f"{100 * level:g}%"


def plot_probability(diag: GEVDiagnostics, ax: Axes | None = None) -> Figure:
    """Probability plot: fitted CDF at the sorted maxima against ``i / (n + 1)``, with envelope.

    Args:
        diag: from `gev_diagnostics`; the panel draws its `probability`.
        ax: axes to draw on; `None` makes a new figure.

    Returns:
        The figure holding the axes.

    Example:
        >>> diag = GEVDiagnostics.from_dict(certificate.diagnostics["gev"])  # what it carries
        >>> plot_probability(diag).axes[0].get_xlim() == (0.0, 1.0)  # probabilities
        True
    """
    figure, ax = _panel(diag, ax)
    p = diag.probability
    _band(ax, p.empirical, p.lower, p.upper, f"{_pct(diag.band)} simulated envelope")
    ax.plot([0.0, 1.0], [0.0, 1.0], color="tab:gray", linewidth=0.8)
    _points(ax, p.empirical, p.model)
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(0.0, 1.0)
    _titles(ax, "empirical probability i / (n + 1)", "fitted GEV probability", "Probability plot")
    return figure


def plot_quantile(diag: GEVDiagnostics, ax: Axes | None = None) -> Figure:
    """Quantile plot: sorted maxima against the fitted quantiles, with envelope.

    Args:
        diag: from `gev_diagnostics`; the panel draws its `quantile`.
        ax: axes to draw on; `None` makes a new figure.

    Returns:
        The figure holding the axes.

    Example:
        >>> diag = GEVDiagnostics.from_dict(certificate.diagnostics["gev"])  # what it carries
        >>> plot_quantile(diag).savefig(tmp_path / "quantile.png")
    """
    figure, ax = _panel(diag, ax)
    q = diag.quantile
    _band(ax, q.model, q.lower, q.upper, f"{_pct(diag.band)} simulated envelope")
    finite = np.concatenate([q.model, q.empirical])
    finite = finite[np.isfinite(finite)]
    low, high = float(finite.min()), float(finite.max())
    ax.plot([low, high], [low, high], color="tab:gray", linewidth=0.8)
    _points(ax, q.model, q.empirical)
    _titles(ax, "fitted GEV quantile", "sorted block maxima", "Quantile plot")
    return figure


def plot_return_level(diag: GEVDiagnostics, ax: Axes | None = None) -> Figure:
    """Return level against return period (log scale) with the bootstrap band and the maxima.

    Args:
        diag: from `gev_diagnostics`; the panel draws its `return_level`.
        ax: axes to draw on; `None` makes a new figure.

    Returns:
        The figure holding the axes.

    Example:
        >>> diag = GEVDiagnostics.from_dict(certificate.diagnostics["gev"])  # what it carries
        >>> plot_return_level(diag).axes[0].get_xscale()
        'log'
    """
    figure, ax = _panel(diag, ax)
    r = diag.return_level
    _band(ax, r.periods, r.lower, r.upper, f"{_pct(diag.band)} bootstrap band ({r.refits} refits)")
    ax.plot(r.periods, r.level, color="tab:blue", label="fitted GEV")
    _points(ax, r.empirical_periods, r.empirical_levels)
    ax.set_xscale("log")
    _titles(ax, "return period (blocks)", "return level", "Return level plot")
    return figure


def plot_profile(diag: GEVDiagnostics, ax: Axes | None = None) -> Figure:
    """Profile deviance of the bound's quantile, with the cut that defines the bound.

    Args:
        diag: from `gev_diagnostics`; the panel draws its `profile`.
        ax: axes to draw on; `None` makes a new figure.

    Returns:
        The figure holding the axes.

    Example:
        >>> diag = GEVDiagnostics.from_dict(certificate.diagnostics["gev"])  # what it carries
        >>> figure = plot_profile(diag)
        >>> figure.savefig(tmp_path / "profile.png")
    """
    figure, ax = _panel(diag, ax)
    prof = diag.profile
    shown = np.isfinite(prof.deviance)
    ax.plot(prof.values[shown], prof.deviance[shown], color="tab:blue", marker=".", label="profile")
    ax.axhline(
        prof.cut,
        color="tab:gray",
        linestyle=":",
        label=f"cut: one-sided {_pct(prof.confidence)}",
    )
    ax.axvline(prof.estimate, color="tab:blue", linestyle="--", linewidth=0.8, label="estimate")
    if math.isfinite(prof.bound):
        ax.axvline(prof.bound, color="tab:red", linestyle="--", label=f"bound {prof.bound:.4g}")
    top = max(2.5 * prof.cut, 1.0)
    ax.set_ylim(-0.05 * top, top)
    _titles(
        ax,
        f"{_pct(prof.content)} quantile of the block maximum",
        "profile deviance",
        "Profile likelihood of the bound",
        legend="upper center",
    )
    return figure


def plot_diagnostics(diag: GEVDiagnostics) -> Figure:
    """The four diagnostic panels in a 2x2 grid, in ``plot.gev``'s order.

    Probability and quantile plots on top, return level and the bound's profile below.

    Args:
        diag: from `gev_diagnostics`.

    Returns:
        A new figure with four axes.

    Example:
        >>> from assay.certify.diagnostics import gev_diagnostics
        >>> from assay.certify.gev import fit_gev
        >>> from assay.certify.gev_distribution import gev_sample
        >>> x = np.asarray(gev_sample(jax.random.key(0), 0.0, 1.0, -0.1, (200,)))
        >>> diag = gev_diagnostics(fit_gev(x), key=jax.random.key(1), simulations=250)
        >>> len(plot_diagnostics(diag).axes)
        4
    """
    _check(diag)
    figure = Figure(figsize=(10.0, 8.0), layout="constrained")
    axes = figure.subplots(2, 2)
    plot_probability(diag, axes[0, 0])
    plot_quantile(diag, axes[0, 1])
    plot_return_level(diag, axes[1, 0])
    plot_profile(diag, axes[1, 1])
    mu, sigma, xi = diag.params
    figure.suptitle(
        f"GEV fit of {diag.n} block maxima: mu {mu:.4g}, sigma {sigma:.4g}, xi {xi:.3g}"
    )
    return figure
