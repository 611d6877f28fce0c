"""Figures of peaks-over-threshold fits: threshold stability and the fitted tail.

Every function draws on a given `matplotlib.axes.Axes` or on a new `matplotlib.figure.Figure`
(no pyplot state, no `plt.show`), and returns the figure; save it with `figure.savefig(path)`.
"""

from __future__ import annotations

import math

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from assay.certify.pot import POTFit
from assay.report.figures import _axes

__all__ = ["plot_pot_tail", "plot_threshold_stability"]


def _check_fit(fit: object) -> POTFit:
    if not isinstance(fit, POTFit):
        raise ValueError(f"expected a POTFit (from fit_pot), got {type(fit).__name__}")
    return fit


def _stability_panel(
    ax: Axes, u: np.ndarray, est: np.ndarray, low: np.ndarray, high: np.ndarray, color: str
) -> None:
    """Estimates with interval bars; candidates without an interval as hollow markers."""
    has = np.isfinite(low) & np.isfinite(high)
    ax.errorbar(
        u[has],
        est[has],
        yerr=np.stack([est[has] - low[has], high[has] - est[has]]),
        fmt="o",
        color=color,
        markersize=4,
        capsize=2,
    )
    if np.any(~has):
        ax.plot(
            u[~has],
            est[~has],
            "o",
            markerfacecolor="none",
            color=color,
            markersize=4,
            label="irregular fit (no interval)",
        )


def plot_threshold_stability(fit: POTFit, ax: Axes | None = None) -> Figure:
    """Parameter-stability plot: shape xi and modified scale sigma* against the threshold.

    Each candidate threshold of the fit's stability table is drawn with its estimate and
    interval (at the table's confidence); above a valid threshold both should be constant up to
    sampling variability (Coles 2001, sec. 4.3.1). The threshold the fit uses is marked.

    Args:
        fit: from `fit_pot`.
        ax: axes to draw xi on, with sigma* on a twin y axis; `None` makes a new figure of two
            panels, xi above and sigma* below.

    Returns:
        The figure holding the axes.

    Example:
        >>> from assay.certify.pot import fit_pot, top_order_statistics
        >>> top = top_order_statistics(jax.random.key(0), blocks=100, block_size=100, k=16,
        ...                            tail_quantile=lambda s: -np.log(s))
        >>> figure = plot_threshold_stability(fit_pot(top, block_size=100))
        >>> figure.savefig(tmp_path / "stability.png")
    """
    fit = _check_fit(fit)
    table = fit.stability
    level = f"{100 * table.confidence:.3g}% intervals"
    if ax is None:
        figure = Figure(figsize=(6.4, 6.0), layout="constrained")
        ax_xi, ax_ss = figure.subplots(2, 1, sharex=True)
    else:
        figure, ax_xi = _axes(ax)
        ax_ss = ax_xi.twinx()
    u = table.threshold
    _stability_panel(ax_xi, u, table.xi, table.xi_low, table.xi_high, "tab:blue")
    color_ss = "tab:blue" if ax is None else "tab:orange"
    _stability_panel(
        ax_ss, u, table.sigma_star, table.sigma_star_low, table.sigma_star_high, color_ss
    )
    label = (
        f"{'chosen' if fit.threshold_choice == 'automatic' else 'given'} u = {fit.threshold:.4g}"
    )
    for target in (ax_xi, ax_ss) if ax is None else (ax_xi,):
        target.axvline(fit.threshold, color="tab:red", linestyle="--", label=label)
    ax_xi.set_ylabel("shape ξ", color="tab:blue")
    ax_ss.set_ylabel("modified scale σ* = σ - ξu", color=color_ss)
    (ax_ss if ax is None else ax_xi).set_xlabel("threshold u")
    if table.exceedances.size:
        counts = f"; N_u {table.exceedances[0]:,} to {table.exceedances[-1]:,}"
    else:
        counts = ""
    ax_xi.set_title(f"threshold stability ({level}{counts})", fontsize="medium")
    ax_xi.legend(loc="best", fontsize="small")
    return figure


def plot_pot_tail(fit: POTFit, ax: Axes | None = None) -> Figure:
    """Empirical survival of the exceedances against the fitted tail, on a log scale.

    Points: each exceedance x at its plotting position ``(rank - 1/2) / N`` (N all runs), an
    estimate of ``P(run > x)``. Line: the model ``zeta (1 + xi (x - u) / sigma)^(-1/xi)``, drawn
    a little past the largest run. A bounded fitted tail's end point is marked as what it is, the
    model's extrapolation.

    Args:
        fit: from `fit_pot`.
        ax: axes to draw on; `None` makes a new figure.

    Returns:
        The figure holding the axes.

    Example:
        >>> from assay.certify.pot import fit_pot, top_order_statistics
        >>> top = top_order_statistics(jax.random.key(0), blocks=100, block_size=100, k=16,
        ...                            tail_quantile=lambda s: s ** -0.25)
        >>> figure = plot_pot_tail(fit_pot(top, block_size=100))
        >>> figure.axes[0].get_yscale()
        'log'
    """
    fit = _check_fit(fit)
    figure, ax = _axes(ax)
    x = fit.threshold + np.sort(fit.excesses)[::-1]
    rank = np.arange(1, x.size + 1)
    ax.plot(
        x,
        (rank - 0.5) / fit.n,
        ".",
        color="black",
        markersize=3,
        label=f"exceedances ({fit.exceedances:,} of {fit.n:,} runs)",
    )
    span = float(x[0] - fit.threshold) if x.size else 1.0
    top = fit.threshold + 1.25 * span
    end = fit.endpoint
    if math.isfinite(end):
        top = min(top, end)
    grid = np.linspace(fit.threshold, top, 300)
    model = fit.survival(grid)
    keep = model >= 0.05 / fit.n  # a tenth of the lowest plotting position

    ax.plot(
        grid[keep],
        model[keep],
        color="tab:blue",
        label=f"fitted GPD (ξ = {fit.xi:.3g}, σ = {fit.sigma:.3g})",
    )
    if math.isfinite(end) and end <= fit.threshold + 1.25 * span:
        ax.axvline(end, color="tab:gray", linestyle=":", label="fitted end point (extrapolation)")
    ax.axvline(fit.threshold, color="tab:red", linestyle="--", label=f"u = {fit.threshold:.4g}")
    ax.set_yscale("log")
    ax.set_xlabel("run value x")
    ax.set_ylabel("P(run > x)")
    ax.legend(loc="upper right", fontsize="small")
    return figure
