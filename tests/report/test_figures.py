"""Certificate figures: the expected artists, saved as PNG."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure

from assay.certify.certificate import certify
from assay.problem import DesignProblem
from assay.report.figures import (
    plot_cdf_comparison,
    plot_certificate_cdf,
    plot_certificate_histogram,
)

DESIGN = jnp.array([1.0])


def problem(**kwargs):
    return DesignProblem(
        DESIGN,
        exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Uniform(0.0, 1.0)},
        simulate=lambda theta, phi: theta[0] * phi["a"] + phi["b"],
        cost=lambda trace: trace,
        **kwargs,
    )


@pytest.fixture(scope="module")
def certificates():
    initial = certify(
        problem(), DESIGN, key=jax.random.key(0), blocks=40, block_size=30, holdout=20
    )
    # a second certificate to compare with; plotting needs only its maxima, fit and bound
    shifted = dataclasses.replace(initial, maxima=initial.maxima - 0.5, bound=initial.bound - 0.5)
    return {"initial": initial, "optimized": shifted}


def labels(ax):
    return [text.get_text() for text in ax.get_legend().get_texts()]


def test_cdf_has_empirical_fitted_and_level_curves(certificates, tmp_path):
    certificate = certificates["initial"]
    figure = plot_certificate_cdf(certificate)
    assert isinstance(figure, Figure)
    (ax,) = figure.axes
    names = labels(ax)
    assert names[:2] == ["empirical (40 blocks)", "held out (20 blocks)"]
    stated = f"stated bound {certificate.bound:.3g}"
    assert {"3% level GEVD", "97% level GEVD", "fitted GEV (mle)", stated} <= set(names)
    assert any(isinstance(c, PolyCollection) for c in ax.collections)  # the shaded band
    fitted = next(line for line in ax.get_lines() if line.get_label() == "fitted GEV (mle)")
    x, y = fitted.get_data()
    np.testing.assert_allclose(y, certificate.fit.cdf(x))
    assert np.all(np.diff(y) >= 0)
    bound = next(line for line in ax.get_lines() if line.get_label() == stated)
    assert bound.get_xdata()[0] == certificate.bound
    path = tmp_path / "cdf.png"
    figure.savefig(path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_histogram_has_bars_and_density(certificates, tmp_path):
    certificate = certificates["initial"]
    figure = plot_certificate_histogram(certificate)
    (ax,) = figure.axes
    assert len(ax.patches) > 3
    heights = np.array([patch.get_height() for patch in ax.patches])
    widths = np.array([patch.get_width() for patch in ax.patches])
    np.testing.assert_allclose(np.sum(heights * widths), 1.0)  # a density histogram
    assert {"fitted GEV", f"stated bound {certificate.bound:.3g}"} <= set(labels(ax))
    fitted = next(line for line in ax.get_lines() if line.get_label() == "fitted GEV")
    x, y = fitted.get_data()
    np.testing.assert_allclose(y, np.exp(certificate.fit.logpdf(x)))  # the GEV density
    figure.savefig(tmp_path / "histogram.png")
    assert (tmp_path / "histogram.png").stat().st_size > 0


@pytest.mark.parametrize("plot", [plot_certificate_cdf, plot_certificate_histogram])
def test_a_bound_far_above_the_maxima_is_named_not_drawn_to_scale(certificates, plot):
    certificate = certificates["initial"]
    spread = float(np.ptp(np.concatenate([certificate.maxima, certificate.holdout_maxima])))
    top = float(max(certificate.maxima.max(), certificate.holdout_maxima.max()))
    near = dataclasses.replace(certificate, bound=top + 1.9 * spread)
    (ax,) = plot(near).axes
    assert ax.get_xlim()[1] > near.bound  # drawn to scale
    far = dataclasses.replace(certificate, bound=top + 100 * spread)
    (ax,) = plot(far).axes
    assert f"stated bound {far.bound:.3g} (off the scale, right)" in labels(ax)
    assert ax.get_xlim()[1] < top + 0.5 * spread  # the maxima fill the axes
    assert any(text.get_text() == f"stated bound {far.bound:.3g} →" for text in ax.texts)


def test_comparison_draws_each_certificate_on_given_axes(certificates, tmp_path):
    figure = Figure()
    ax = figure.add_subplot()
    assert plot_cdf_comparison(certificates, ax=ax) is figure
    names = labels(ax)
    for label in certificates:
        assert f"{label}: empirical" in names
        assert f"{label}: fitted GEV" in names
        assert f"{label}: stated bound {certificates[label].bound:.3g}" in names
    figure.savefig(tmp_path / "comparison.png")
    assert (tmp_path / "comparison.png").stat().st_size > 0
    with pytest.raises(ValueError, match="non-empty mapping"):
        plot_cdf_comparison({})
    with pytest.raises(ValueError, match="expected a Certificate"):
        plot_certificate_cdf("certificate")


def test_a_certificate_without_fit_still_plots(tmp_path):
    failing = DesignProblem(
        DESIGN,
        exogenous={"a": dist.Normal(0.0, 1.0)},
        simulate=lambda theta, phi: jnp.where(phi["a"] > 1.5, jnp.nan, phi["a"]),
        cost=lambda trace: trace,
    )
    certificate = certify(
        failing, DESIGN, key=jax.random.key(0), blocks=10, block_size=30, holdout=0, nonfinite="inf"
    )
    assert certificate.fit is None
    for plot in (plot_certificate_cdf, plot_certificate_histogram):
        figure = plot(certificate)
        (ax,) = figure.axes
        assert any("no GEV fit" in text.get_text() for text in ax.texts)
        figure.savefig(tmp_path / "failed.png")
