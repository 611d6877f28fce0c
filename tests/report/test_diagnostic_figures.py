"""Diagnostic figures: each panel draws what its diagnostics hold, and renders to PNG."""

import jax
import numpy as np
import pytest
from matplotlib.collections import PathCollection, PolyCollection
from matplotlib.figure import Figure

from assay.certify.diagnostics import gev_diagnostics
from assay.certify.gev import fit_gev
from assay.certify.gev_distribution import gev_sample
from assay.report.diagnostic_figures import (
    plot_diagnostics,
    plot_probability,
    plot_profile,
    plot_quantile,
    plot_return_level,
)

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def diag():
    # 200 maxima, as in the diagnostics tests, so the batch fitter compiles once
    x = np.asarray(gev_sample(jax.random.key(0), 0.0, 1.0, -0.1, (200,)))
    return gev_diagnostics(fit_gev(x), key=jax.random.key(1), simulations=250)


def labels(ax):
    return [text.get_text() for text in ax.get_legend().get_texts()]


def saved(figure, path):
    figure.savefig(path)
    return path.read_bytes()[:8] == PNG


def scatter_points(ax):
    (points,) = [c for c in ax.collections if isinstance(c, PathCollection)]
    return points.get_offsets()


@pytest.mark.parametrize(
    ("plot", "title"),
    [
        (plot_probability, "Probability plot"),
        (plot_quantile, "Quantile plot"),
        (plot_return_level, "Return level plot"),
        (plot_profile, "Profile likelihood of the bound"),
    ],
)
def test_each_panel_renders(diag, tmp_path, plot, title):
    figure = plot(diag)
    assert isinstance(figure, Figure)
    (ax,) = figure.axes
    assert ax.get_title() == title
    assert saved(figure, tmp_path / "panel.png")


def test_probability_and_quantile_points_and_envelopes(diag):
    ax = plot_probability(diag).axes[0]
    np.testing.assert_array_equal(
        scatter_points(ax), np.column_stack([diag.probability.empirical, diag.probability.model])
    )
    assert any(isinstance(c, PolyCollection) for c in ax.collections)
    assert labels(ax) == ["95% simulated envelope", "block maxima"]
    ax = plot_quantile(diag).axes[0]
    np.testing.assert_array_equal(
        scatter_points(ax), np.column_stack([diag.quantile.model, diag.quantile.empirical])
    )


def test_return_level_is_log_scaled_with_band(diag):
    ax = plot_return_level(diag).axes[0]
    assert ax.get_xscale() == "log"
    curve = next(line for line in ax.get_lines() if line.get_label() == "fitted GEV")
    np.testing.assert_array_equal(curve.get_ydata(), diag.return_level.level)
    assert "95% bootstrap band (250 refits)" in labels(ax)


def test_profile_draws_the_cut_and_the_bound(diag):
    ax = plot_profile(diag).axes[0]
    prof = diag.profile
    cut = next(line for line in ax.get_lines() if line.get_label().startswith("cut"))
    assert cut.get_ydata()[0] == prof.cut
    bound = next(line for line in ax.get_lines() if line.get_label().startswith("bound"))
    assert bound.get_xdata()[0] == prof.bound


def test_panel_on_given_axes(diag, tmp_path):
    figure = Figure()
    ax = figure.add_subplot()
    assert plot_quantile(diag, ax) is figure
    with pytest.raises(ValueError, match="Axes"):
        plot_quantile(diag, ax="not axes")


def test_grid_of_four(diag, tmp_path):
    figure = plot_diagnostics(diag)
    assert [ax.get_title() for ax in figure.axes] == [
        "Probability plot",
        "Quantile plot",
        "Return level plot",
        "Profile likelihood of the bound",
    ]
    assert saved(figure, tmp_path / "diagnostics.png")


def test_rejects_other_values():
    with pytest.raises(ValueError, match="GEVDiagnostics"):
        plot_diagnostics({"probability": []})
