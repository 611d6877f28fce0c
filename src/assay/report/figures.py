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

from assay.certify.certificate import _number
from assay.certify.gev_distribution import gev_cdf

if TYPE_CHECKING:
    from assay.certify.certificate import Certificate

__all__ = [
    "plot_cdf_comparison",
    "plot_certificate_cdf",
    "plot_certificate_histogram",
    "plot_robustness",
]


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


_OFF_SCALE = 2.0
"""A stated bound more than this many times the maxima's range above the largest maximum is
not drawn to scale (the maxima would be a sliver at the left): the legend and a note at the
right edge give its value instead."""


def _range(certificate: Certificate) -> tuple[float, float]:
    """The smallest and largest finite block maximum, fitted and held out."""
    values = np.concatenate([_finite(certificate.maxima), _finite(certificate.holdout_maxima)])
    if not values.size:
        return 0.0, 1.0
    return float(values.min()), float(values.max())


def _bound_in_view(certificate: Certificate) -> bool:
    """Whether the stated bound is finite and near enough the maxima to be drawn to scale."""
    bound = certificate.bound
    if bound is None or not math.isfinite(bound):
        return False
    low, high = _range(certificate)
    span = high - low if high > low else max(abs(high), 1.0)
    return bound <= high + _OFF_SCALE * span


def _grid(certificate: Certificate, extra: float = 0.15) -> np.ndarray:
    low, high = _range(certificate)
    bound = certificate.bound
    if bound is not None and _bound_in_view(certificate):
        low, high = min(low, bound), max(high, bound)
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


def _stated_bound(
    ax: Axes, certificate: Certificate, color: str = "tab:red", prefix: str = ""
) -> None:
    """The stated bound as a dashed line labelled with its value; one too far above the maxima
    (`_OFF_SCALE`) is named in the legend and at the right edge instead; none if infinite."""
    bound = certificate.bound
    if bound is None or not math.isfinite(bound):
        return
    label = f"{prefix}stated bound {_number(bound)}"
    if _bound_in_view(certificate):
        ax.axvline(bound, color=color, linestyle="--", label=label)
        return
    ax.plot([], [], color=color, linestyle="--", label=f"{label} (off the scale, right)")
    ax.annotate(
        f"{label} →",
        xy=(0.99, 0.5),
        xycoords="axes fraction",
        ha="right",
        va="center",
        color=color,
        fontsize="small",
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
    _stated_bound(ax, certificate)
    ax.set_xlabel(_xlabel(certificate))
    ax.set_ylabel("P(block maximum ≤ x)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(loc="lower right", fontsize="small")
    return figure


def plot_certificate_histogram(certificate: Certificate, ax: Axes | None = None) -> Figure:
    """Histogram of the fitted block maxima with the fitted GEV density and the bound.

    Args:
        certificate: from `certify` or `sensitivity`; its held-out maxima are not drawn.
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
    _stated_bound(ax, certificate)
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
        _stated_bound(ax, certificate, color=color, prefix=f"{label}: ")
    first = next(iter(certificates.values()))
    ax.set_xlabel(_xlabel(first))
    ax.set_ylabel("P(block maximum ≤ x)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(loc="lower right", fontsize="small")
    return figure


def plot_robustness(
    robustness: Mapping[str, np.ndarray],
    certificates: Mapping[str, Certificate],
    requirement: str,
    ax: Axes | None = None,
) -> Figure:
    """Histograms of an STL requirement's robustness over runs, with each certificate on it.

    A certificate of the metric "requirement" bounds its violation (the negative robustness):
    its stated bound b says that the worst run of a block has robustness at least -b, drawn as
    a dashed line in the design's colour; robustness below 0 fails the requirement.

    Args:
        robustness: label -> the robustness of each of a set of runs of that design.
        certificates: label -> the certificate of the requirement for that design (a label
            without one draws only its histogram).
        requirement: the requirement's text, for the title.
        ax: axes to draw on; `None` makes a new figure.

    Returns:
        The figure holding the axes.

    Example:
        >>> figure = plot_robustness({"initial": np.array([0.1, 0.3, -0.05])}, {}, "G(x > 0)")
        >>> figure.axes[0].get_xlabel()
        'robustness (< 0: the requirement fails)'
    """
    if not isinstance(robustness, Mapping) or not robustness:
        raise ValueError(
            f"robustness must be a non-empty mapping label -> values, got {robustness!r}"
        )
    figure, ax = _axes(ax)
    for index, (label, values) in enumerate(robustness.items()):
        color = f"C{index % 10}"
        values = _finite(np.asarray(values, dtype=np.float64))
        failing = np.mean(values < 0.0) if values.size else 0.0
        ax.hist(
            values,
            bins=60,
            color=color,
            alpha=0.45,
            label=f"{label}: {values.size} runs, {failing:.2%} fail",
        )
        certificate = certificates.get(label)
        bound = None if certificate is None else certificate.bound
        if bound is not None and math.isfinite(bound):
            ax.axvline(
                -bound,
                color=color,
                linestyle="--",
                label=f"{label}: worst run of a block ≥ {_number(-bound)} (certified)",
            )
    ax.axvline(0.0, color="black", linewidth=0.8)
    ax.set_xlabel("robustness (< 0: the requirement fails)")
    ax.set_ylabel("runs")
    ax.set_title(requirement, fontsize="small")
    ax.legend(loc="upper right", fontsize="small")
    return figure
