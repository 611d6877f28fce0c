"""Figures of certificates: CDFs with level bands (the paper's Figs. 9 and 11) and histograms.

Every function draws on a given `matplotlib.axes.Axes` or on a new `matplotlib.figure.Figure`
(no pyplot state, no `plt.show`), and returns the figure; save it with `figure.savefig(path)`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING

import jax
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from assay.certify.gev import gev_cdf

if TYPE_CHECKING:
    from assay.certify.certificate import Certificate

__all__ = ["plot_cdf_comparison", "plot_certificate_cdf", "plot_certificate_histogram"]


def _axes(ax: Axes | None) -> tuple[Figure, Axes]:
    if ax is None:
        figure = Figure(figsize=(6.4, 4.4), layout="constrained")
        return figure, figure.add_subplot()
    if not isinstance(ax, Axes):
        raise ValueError(f"ax must be a matplotlib Axes or None, got {type(ax).__name__}")
    root = ax.get_figure(root=True)
    if not isinstance(root, Figure):
        raise ValueError("ax must belong to a matplotlib Figure")
    return root, ax


def _finite(values: np.ndarray) -> np.ndarray:
    values = np.asarray(values, dtype=np.float64)
    return values[np.isfinite(values)]


def _grid(certificate: Certificate, extra: float = 0.15) -> np.ndarray:
    values = np.concatenate([_finite(certificate.maxima), _finite(certificate.holdout_maxima)])
    if certificate.bound is not None and math.isfinite(certificate.bound):
        values = np.append(values, certificate.bound)
    low, high = float(values.min()), float(values.max())
    span = high - low if high > low else max(abs(high), 1.0)
    return np.linspace(low - extra * span, high + extra * span, 400)


def _gev_cdf(x: np.ndarray, mu: float, sigma: float, xi: float) -> np.ndarray:
    with jax.enable_x64(True):
        return np.asarray(gev_cdf(x, mu, sigma, xi), dtype=np.float64)


def _ecdf(ax: Axes, values: np.ndarray, **style: object) -> None:
    values = np.sort(np.asarray(values, dtype=np.float64))
    n = values.shape[0]
    ax.step(values, np.arange(1, n + 1) / n, where="post", **style)  # type: ignore[arg-type]


def _xlabel(certificate: Certificate) -> str:
    if certificate.kind == "sensitivity":
        names = ", ".join(certificate.vary or ())
        return f"largest slope of {certificate.metric} in ({names}) per block"
    return f"largest {certificate.metric} per block of {certificate.block_size:,}"


def _no_fit_note(ax: Axes, certificate: Certificate) -> None:
    ax.text(
        0.02,
        0.95,
        f"no GEV fit: {certificate.failures:,} failed simulations",
        transform=ax.transAxes,
        va="top",
    )


def _check_certificate(certificate: object) -> None:
    from assay.certify.certificate import Certificate

    if not isinstance(certificate, Certificate):
        raise ValueError(f"expected a Certificate, got {type(certificate).__name__}")


def plot_certificate_cdf(certificate: Certificate, ax: Axes | None = None) -> Figure:
    """Empirical CDF of the block maxima with the fitted GEV CDF and its level band.

    Draws the empirical CDF of the fitted and of the held-out maxima, the fitted GEV CDF, the
    GEV CDFs at the `1 - confidence` and `confidence` levels of the parameters (the paper's 3%
    and 97% level GEVDs) with the band between them shaded, and the stated bound.

    Args:
        certificate: from `certify` or `sensitivity`.
        ax: axes to draw on; `None` makes a new figure.

    Returns:
        The figure holding the axes.

    Example:
        >>> figure = plot_certificate_cdf(certificate)
        >>> figure.savefig(tmp_path / "certificate_cdf.png")
    """
    _check_certificate(certificate)
    figure, ax = _axes(ax)
    grid = _grid(certificate)
    _ecdf(ax, certificate.maxima, color="black", label=f"empirical ({certificate.blocks} blocks)")
    if certificate.holdout:
        _ecdf(
            ax,
            _finite(certificate.holdout_maxima),
            color="tab:gray",
            linestyle="--",
            label=f"held out ({certificate.holdout} blocks)",
        )
    fit = certificate.fit
    if fit is not None:
        low_level = 1.0 - certificate.confidence
        low = _gev_cdf(grid, *fit.level_params(low_level))
        high = _gev_cdf(grid, *fit.level_params(certificate.confidence))
        ax.fill_between(
            grid, np.minimum(low, high), np.maximum(low, high), color="tab:blue", alpha=0.2
        )
        ax.plot(
            grid, low, color="tab:blue", linestyle=":", label=f"{100 * low_level:.3g}% level GEVD"
        )
        ax.plot(
            grid,
            high,
            color="tab:blue",
            linestyle="-.",
            label=f"{100 * certificate.confidence:.3g}% level GEVD",
        )
        ax.plot(grid, fit.cdf(grid), color="tab:blue", label=f"fitted GEV ({fit.method})")
    else:
        _no_fit_note(ax, certificate)
    if certificate.bound is not None and math.isfinite(certificate.bound):
        ax.axvline(certificate.bound, color="tab:red", linestyle="--", label="bound")
    ax.set_xlabel(_xlabel(certificate))
    ax.set_ylabel("P(block maximum ≤ x)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(loc="lower right", fontsize="small")
    return figure


def plot_certificate_histogram(certificate: Certificate, ax: Axes | None = None) -> Figure:
    """Histogram of the fitted block maxima with the fitted GEV density and the bound.

    Args:
        certificate: from `certify` or `sensitivity`.
        ax: axes to draw on; `None` makes a new figure.

    Returns:
        The figure holding the axes.

    Example:
        >>> plot_certificate_histogram(certificate).savefig(tmp_path / "maxima.png")
    """
    _check_certificate(certificate)
    figure, ax = _axes(ax)
    values = _finite(certificate.maxima)
    ax.hist(values, bins="auto", density=True, color="tab:gray", alpha=0.6, label="block maxima")
    if certificate.fit is not None:
        grid = _grid(certificate)
        ax.plot(grid, np.exp(certificate.fit.logpdf(grid)), color="tab:blue", label="fitted GEV")
    else:
        _no_fit_note(ax, certificate)
    if certificate.bound is not None and math.isfinite(certificate.bound):
        ax.axvline(certificate.bound, color="tab:red", linestyle="--", label="bound")
    ax.set_xlabel(_xlabel(certificate))
    ax.set_ylabel("density")
    ax.legend(loc="upper right", fontsize="small")
    return figure


def plot_cdf_comparison(certificates: Mapping[str, Certificate], ax: Axes | None = None) -> Figure:
    """Empirical and fitted CDFs of several certificates on one axes (initial vs optimized).

    Args:
        certificates: label -> certificate, drawn in order, one colour each.
        ax: axes to draw on; `None` makes a new figure.

    Returns:
        The figure holding the axes.

    Example:
        >>> figure = plot_cdf_comparison({"initial": certificate, "optimized": certificate})
        >>> len(figure.axes)
        1
    """
    if not isinstance(certificates, Mapping) or not certificates:
        raise ValueError(
            f"certificates must be a non-empty mapping label -> Certificate, got {certificates!r}"
        )
    for certificate in certificates.values():
        _check_certificate(certificate)
    figure, ax = _axes(ax)
    colors = [f"C{i % 10}" for i in range(len(certificates))]
    for (label, certificate), color in zip(certificates.items(), colors, strict=True):
        _ecdf(ax, certificate.maxima, color=color, alpha=0.6, label=f"{label}: empirical")
        if certificate.fit is not None:
            grid = _grid(certificate)
            ax.plot(grid, certificate.fit.cdf(grid), color=color, label=f"{label}: fitted GEV")
        if certificate.bound is not None and math.isfinite(certificate.bound):
            ax.axvline(
                certificate.bound,
                color=color,
                linestyle="--",
                label=f"{label}: bound {certificate.bound:.3g}",
            )
    first = next(iter(certificates.values()))
    ax.set_xlabel(_xlabel(first))
    ax.set_ylabel("P(block maximum ≤ x)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(loc="lower right", fontsize="small")
    return figure
