"""The four panels of R's ``plot.gev`` for a maximum-likelihood GEV fit, as data.

`gev_diagnostics` simulates samples from the fit and refits each (`fit_gev_batch`): a
probability plot and a quantile plot with pointwise envelopes, a return-level plot with a
parametric-bootstrap band, and the profile likelihood of the bound's quantile with the cut that
defines the bound (`GEVDiagnostics`). The simulation and refit helpers serve the
Anderson-Darling test's calibrated p-value too (`assay.certify.diagnostics_anderson_darling`).
"""

from __future__ import annotations

import abc
import functools
import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats
from jaxtyping import Array, Float

from assay._types import Key
from assay.certify.batched import fit_gev_batch
from assay.certify.gev import GEVFit
from assay.certify.gev_distribution import gev_cdf, gev_quantile, gev_sample
from assay.certify.records import Record

__all__ = [
    "BoundProfile",
    "GEVDiagnostics",
    "ProbabilityPlot",
    "QuantilePlot",
    "ReturnLevelPlot",
    "gev_diagnostics",
]

_PERIODS = 100
"""Return periods on the return-level curve, log-spaced from 1.1 to 10 n blocks."""

_IRREGULAR_WARN = 0.1
"""Fraction of irregular bootstrap refits above which the diagnostics say so."""


# --------------------------------------------------------------------------------------------
# Result values
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Enveloped(Record, abc.ABC):
    """A plot of empirical against model values with a pointwise envelope; its JSON adds how
    many points leave it. What each field holds is the subclass's."""

    empirical: Float[np.ndarray, " n"]
    model: Float[np.ndarray, " n"]
    lower: Float[np.ndarray, " n"]
    upper: Float[np.ndarray, " n"]

    @abc.abstractmethod
    def _plotted(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The plotted points and the envelope's lower and upper edges."""

    @property
    def outside(self) -> int:
        """How many plotted points lie outside the envelope."""
        points, lower, upper = self._plotted()
        return int(np.sum((points < lower) | (points > upper)))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``outside`` is derived, for readers of the JSON)."""
        return {**super().to_dict(), "outside": self.outside}


@dataclass(frozen=True, eq=False)
class ProbabilityPlot(_Enveloped):
    """Probability plot: model CDF at the sorted maxima against their plotting positions.

    Attributes:
        empirical: plotting positions ``i / (n + 1)``, i = 1..n.
        model: the fitted CDF at the i-th smallest maximum.
        lower: lower edge of the simulated pointwise envelope of ``model``: the ``(1 - band)
            / 2`` quantile over simulated samples of their own refitted CDF at their i-th
            order statistic.
        upper: upper edge of the envelope.
    """

    def _plotted(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.model, self.lower, self.upper


@dataclass(frozen=True, eq=False)
class QuantilePlot(_Enveloped):
    """Quantile plot: sorted maxima against the model quantiles at their plotting positions.

    Attributes:
        empirical: the sorted maxima.
        model: fitted quantiles at ``i / (n + 1)``.
        lower: lower edge of the pointwise envelope of the i-th smallest maximum: the fitted
            quantile function at the probability plot's envelope, so that a point leaves one
            plot's envelope exactly when it leaves the other's.
        upper: upper edge of the envelope.
    """

    def _plotted(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.empirical, self.lower, self.upper


@dataclass(frozen=True, eq=False)
class ReturnLevelPlot(Record):
    """Return level against return period, with a parametric-bootstrap band.

    The return level of period T blocks is the ``1 - 1/T`` quantile of the block maximum: the
    level exceeded on average once in T blocks.

    Attributes:
        periods: return periods in blocks, log-spaced from 1.1 to 10 n.
        level: the fitted return levels.
        lower: lower edge of the pointwise bootstrap band (refitted curves).
        upper: upper edge of the band.
        empirical_periods: ``(n + 1) / (n + 1 - i)``, the period of the i-th smallest maximum.
        empirical_levels: the sorted maxima.
        refits: bootstrap refits that entered the band (regular ones).
        irregular: bootstrap refits dropped as irregular (see `BatchFit.regular`).
    """

    periods: Float[np.ndarray, " m"]
    level: Float[np.ndarray, " m"]
    lower: Float[np.ndarray, " m"]
    upper: Float[np.ndarray, " m"]
    empirical_periods: Float[np.ndarray, " n"]
    empirical_levels: Float[np.ndarray, " n"]
    refits: int
    irregular: int


@dataclass(frozen=True, eq=False)
class BoundProfile(Record):
    """Profile likelihood of the ``content`` quantile of the block maximum.

    The MLE bound (``fit.bound(content, confidence, "coherent")``) is where the profile
    deviance rises to ``cut`` above the estimate.

    Attributes:
        values: grid of values of the quantile, increasing; it holds ``estimate``.
        deviance: ``2 (max log-likelihood - profile log-likelihood)`` at each value (``inf``
            where no GEV with xi in the fitted range has that quantile and holds the data).
        cut: the chi-square (1 df) quantile at ``2 confidence - 1``: a one-sided limit at
            ``confidence``.
        estimate: the maximum-likelihood estimate of the quantile.
        bound: the upper limit, where the deviance crosses ``cut`` (``inf`` when it never does).
        content: the quantile's probability.
        confidence: the bound's confidence level.
    """

    values: Float[np.ndarray, " k"]
    deviance: Float[np.ndarray, " k"]
    cut: float
    estimate: float
    bound: float
    content: float
    confidence: float


@dataclass(frozen=True, eq=False)
class GEVDiagnostics(Record):
    """The four diagnostic panels of a GEV fit, as data (R's ``gev.diag`` / ``plot.gev``).

    Attributes:
        params: the fit's (mu, sigma, xi).
        n: number of maxima fitted.
        band: pointwise level of the envelopes and of the return-level band.
        simulations: samples of size n simulated from the fit (for the envelopes and, refitted,
            for the return-level band).
        probability: the probability plot.
        quantile: the quantile plot.
        return_level: the return-level plot.
        profile: the profile likelihood of the bound's quantile.
        warnings: plain-language concerns; empty when none.
    """

    params: tuple[float, float, float]
    n: int
    band: float
    simulations: int
    probability: ProbabilityPlot
    quantile: QuantilePlot
    return_level: ReturnLevelPlot
    profile: BoundProfile
    warnings: tuple[str, ...] = ()


# --------------------------------------------------------------------------------------------
# gev_diagnostics
# --------------------------------------------------------------------------------------------


@functools.cache
def _simulate() -> Any:
    """Compiled: ``n_sims`` samples of size n from GEV(params), each sorted."""

    def run(key: Key, params: Array, n_sims: int, n: int) -> Array:
        return jnp.sort(gev_sample(key, params[0], params[1], params[2], (n_sims, n)), axis=1)

    return jax.jit(run, static_argnums=(2, 3))


@functools.cache
def _bands() -> Any:
    """Compiled: pointwise bands of the refitted probability plots and return-level curves.

    ``sims`` (B, n) are sorted simulated samples, ``theta`` (B, 3) their refits, ``keep`` the
    regular refits (the others are left out as NaN).
    """

    def run(
        sims: Array, theta: Array, keep: Array, probability: Array, probs: Array
    ) -> tuple[Array, Array]:
        mu, sigma, xi = (theta[:, i : i + 1] for i in range(3))
        cdf = jnp.where(keep[:, None], gev_cdf(sims, mu, sigma, xi), jnp.nan)
        levels = gev_quantile(probability[None, :], mu, sigma, xi)
        levels = jnp.where(keep[:, None], levels, jnp.nan)
        return jnp.nanquantile(cdf, probs, axis=0), jnp.nanquantile(levels, probs, axis=0)

    return jax.jit(run)


def _refit(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Maximum-likelihood refits of the rows of ``samples``: (B, 3) parameters, regular mask.

    `fit_gev_batch` runs the rows in fixed-size chunks, so it compiles once per sample-size
    bucket whatever the number of simulations.
    """
    fits = fit_gev_batch(samples)
    theta = np.stack([fits.mu, fits.sigma, fits.xi], axis=1)
    ok = np.asarray(fits.regular, dtype=bool) & np.all(np.isfinite(theta), axis=1)
    return theta, ok & (theta[:, 1] > 0.0)


def _bound_profile(fit: GEVFit, content: float, confidence: float, points: int) -> BoundProfile:
    """Profile deviance of the ``content`` quantile on a grid around the MLE (gev.py's profile)."""
    cut = float(scipy.stats.chi2.ppf(2.0 * confidence - 1.0, 1))
    bound = fit.bound(content, confidence, "coherent")
    assert bound is not None  # only the "order" rule gives None
    prof, loc, scale, v_hat = fit._profile("quantile", content)
    estimate = loc + scale * v_hat
    if math.isfinite(bound) and bound > estimate:
        width = 1.5 * (bound - estimate)
    else:
        # The profile never reaches the cut upwards: show a few scales of the fit around it.
        width = 3.0 * fit.sigma
    half = (points - 1) // 2
    below = estimate - width * np.linspace(1.0, 0.0, half + 1)[:-1]
    above = estimate + width * np.linspace(0.0, 1.0, half + 1)
    values = np.concatenate([below, above])
    deviance = np.empty_like(values)
    with jax.enable_x64(True):
        # Walk outwards from the estimate on each side, each point warm-started from the last.
        for side in (range(half, values.size), range(half - 1, -1, -1)):
            warm = None
            for i in side:
                f, phi = prof.value(float((values[i] - loc) / scale), warm)
                deviance[i] = 2.0 * (f - prof.nll_min)
                if math.isfinite(f):
                    warm = phi
    return BoundProfile(
        values=values,
        deviance=deviance,
        cut=cut,
        estimate=float(estimate),
        bound=float(bound),
        content=float(content),
        confidence=float(confidence),
    )


def _check_key(key: Any) -> None:
    typed = isinstance(key, jax.Array) and jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)
    legacy = isinstance(key, jax.Array) and key.dtype == jnp.uint32 and key.shape == (2,)
    if not (typed and key.shape == ()) and not legacy:
        shown = f"{type(key).__name__} {getattr(key, 'dtype', '')}{getattr(key, 'shape', '')}"
        raise ValueError(f"key must be one JAX random key such as jax.random.key(0), got {shown}")


def gev_diagnostics(
    fit: GEVFit,
    *,
    key: Key,
    content: float = 0.97,
    confidence: float = 0.97,
    simulations: int = 1000,
    band: float = 0.95,
    profile_points: int = 21,
) -> GEVDiagnostics:
    """The diagnostic panels of a maximum-likelihood GEV fit, as data.

    ``simulations`` samples of size n are drawn from the fit and each is refitted by maximum
    likelihood (`fit_gev_batch`); irregular refits are dropped and counted.

    * Probability plot: the fitted CDF at the i-th smallest maximum against ``i / (n + 1)``,
      with the pointwise ``band`` envelope of the same quantity for the simulated samples:
      each sample's refitted CDF at its i-th order statistic. The refit matters: the points
      are the CDF of a model fitted to the very data plotted, which pulls them towards the
      diagonal, and envelopes of the fitted CDF at simulated order statistics (without
      refitting, as ``gev.diag`` draws them) contained every point of almost every GEV
      sample in a check here (pointwise coverage 0.9995 for a 95% band, 200 maxima); the
      refitted envelopes covered at their nominal rate (0.950 over 40 samples).
    * Quantile plot: the sorted maxima against the fitted quantiles at ``i / (n + 1)``, with
      the fitted quantile function of the probability plot's envelope.
    * Return-level plot: the ``1 - 1/T`` quantile against the period T (1.1 to 10 n blocks), the
      sorted maxima at their empirical periods, and a parametric-bootstrap band: pointwise
      quantiles of the refitted return-level curves. Percentile bands of high quantiles run
      a little narrow: the 95% band from 250 refits covered the true return level of 10 and
      100 blocks in 36 and 35 of 40 GEV samples of 200 maxima (nominal 0.94 for 250 draws).
    * Profile: the profile deviance of the ``content`` quantile on a grid around its estimate,
      and the cut ``chi2_1(2 confidence - 1)`` that defines the MLE bound.

    The envelopes and the bootstrap band come from one set of simulated samples and refits:
    the same key gives the same diagnostics.

    Args:
        fit: a maximum-likelihood fit (``fit_gev(data)``).
        key: JAX random key for the simulations.
        content: probability of the bound's quantile, in (0, 1).
        confidence: the bound's one-sided confidence level, in (0.5, 1).
        simulations: samples simulated from the fit, at least 20.
        band: pointwise level of the envelopes and of the return-level band, in (0, 1).
        profile_points: grid size of the profile, odd, at least 5.

    Returns:
        A `GEVDiagnostics`.

    Raises:
        ValueError: a Bayesian fit, or an argument out of range.

    Example:
        >>> from assay.certify.gev import fit_gev
        >>> from assay.certify.gev_distribution import gev_sample
        >>> x = np.asarray(gev_sample(jax.random.key(0), 0.0, 1.0, -0.1, (200,)))
        >>> fit = fit_gev(x)
        >>> diag = gev_diagnostics(fit, key=jax.random.key(1), simulations=250)
        >>> diag.profile.bound == fit.bound(0.97, 0.97), diag.return_level.refits
        (True, 250)
    """
    if not isinstance(fit, GEVFit):
        raise ValueError(f"fit must be a GEVFit from fit_gev, got {type(fit).__name__}")
    if fit.method != "mle":
        raise ValueError(
            "gev_diagnostics needs a maximum-likelihood fit (its profile likelihood and "
            f"bootstrap refits are MLE), got method={fit.method!r}; use fit_gev(fit.data)"
        )
    _check_key(key)
    if not (0.0 < content < 1.0):
        raise ValueError(f"content must be in (0, 1), got {content!r}")
    if not (0.5 < confidence < 1.0):
        raise ValueError(
            f"confidence must be in (0.5, 1) for a one-sided bound, got {confidence!r}"
        )
    if not (0.0 < band < 1.0):
        raise ValueError(f"band must be in (0, 1), got {band!r}")
    if not isinstance(simulations, int) or simulations < 20:
        raise ValueError(f"simulations must be an integer >= 20, got {simulations!r}")
    if not isinstance(profile_points, int) or profile_points < 5 or profile_points % 2 == 0:
        raise ValueError(f"profile_points must be an odd integer >= 5, got {profile_points!r}")

    n = fit.n
    x = np.sort(np.asarray(fit.data, dtype=np.float64))
    positions = np.arange(1, n + 1) / (n + 1.0)
    probs = np.array([(1.0 - band) / 2.0, (1.0 + band) / 2.0])
    periods = np.geomspace(1.1, 10.0 * n, _PERIODS)
    params = (fit.mu, fit.sigma, fit.xi)
    with jax.enable_x64(True):
        sims = np.asarray(_simulate()(key, jnp.asarray(params), simulations, n))
    theta, keep = _refit(sims)
    with jax.enable_x64(True):
        p_band, r_band = (
            np.asarray(a)
            for a in _bands()(
                jnp.asarray(sims),
                jnp.asarray(theta),
                jnp.asarray(keep),
                jnp.asarray(1.0 - 1.0 / periods),
                jnp.asarray(probs),
            )
        )
    q_band = fit.quantile(p_band)
    refits = int(keep.sum())
    irregular = simulations - refits
    warnings = []
    if irregular > _IRREGULAR_WARN * simulations:
        warnings.append(
            f"{irregular} of {simulations} bootstrap refits were irregular (no interior "
            "maximum of the likelihood) and were left out of the return-level band; the band "
            "may be too narrow."
        )
    return GEVDiagnostics(
        params=(float(fit.mu), float(fit.sigma), float(fit.xi)),
        n=n,
        band=float(band),
        simulations=simulations,
        probability=ProbabilityPlot(positions, fit.cdf(x), p_band[0], p_band[1]),
        quantile=QuantilePlot(x, fit.quantile(positions), q_band[0], q_band[1]),
        return_level=ReturnLevelPlot(
            periods=periods,
            level=fit.quantile(1.0 - 1.0 / periods),
            lower=r_band[0],
            upper=r_band[1],
            empirical_periods=1.0 / (1.0 - positions),
            empirical_levels=x,
            refits=refits,
            irregular=irregular,
        ),
        profile=_bound_profile(fit, content, confidence, profile_points),
        warnings=tuple(warnings),
    )
