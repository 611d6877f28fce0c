"""Diagnostics of a GEV fit that a statistician expects (ismev's ``gev.diag``, evd's ``plot.gev``).

Three entry functions, each returning a frozen, JSON-ready value:

* `gev_diagnostics`: the four panels of ``plot.gev`` as data. A probability plot and a quantile
  plot with simulated pointwise envelopes, a return-level plot with a parametric-bootstrap band
  (each simulated sample refitted), and the profile likelihood of the bound's quantile with the
  cut that defines the bound.
* `anderson_darling`: the Anderson-Darling test of held-out maxima against the fitted GEV, fully
  specified (the fit did not see those maxima). It weighs the tails, where a certificate lives,
  more than the KS tests of `assay.certify.soundness` do.
* `block_size_stability`: does the fit survive doubling the block size? Under the GEV the maximum
  of two consecutive blocks is again GEV, with parameters predicted by the one-block fit; a fit
  of the merged maxima that disagrees says that the blocks may be too small for the GEV.

The figures are drawn by `assay.report.diagnostic_figures`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats
from jaxtyping import Array, ArrayLike, Float

from assay._types import Key
from assay.certify.batched import fit_gev_batch
from assay.certify.gev import GEVFit, fit_gev, gev_cdf, gev_logpdf, gev_quantile, gev_sample
from assay.certify.gev_distribution import _expm1_over, _log1p_over
from assay.certify.gev_likelihood import _nll_hess, _padded

__all__ = [
    "ADTest",
    "BoundProfile",
    "GEVDiagnostics",
    "ProbabilityPlot",
    "QuantilePlot",
    "ReturnLevelPlot",
    "Stability",
    "StabilityRow",
    "anderson_darling",
    "block_size_stability",
    "gev_diagnostics",
]

_PERIODS = 100
"""Return periods on the return-level curve, log-spaced from 1.1 to 10 n blocks."""

_IRREGULAR_WARN = 0.1
"""Fraction of irregular bootstrap refits above which the diagnostics say so."""


def _floats(values: Any) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).ravel()]


def _array(values: Any) -> np.ndarray:
    return np.asarray(values, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Result values
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ProbabilityPlot:
    """Probability plot: model CDF at the sorted maxima against their plotting positions.

    Attributes:
        empirical: plotting positions ``i / (n + 1)``, i = 1..n.
        model: the fitted CDF at the i-th smallest maximum.
        lower: lower edge of the simulated pointwise envelope of ``model``: the ``(1 - band)
            / 2`` quantile over simulated samples of their own refitted CDF at their i-th
            order statistic.
        upper: upper edge of the envelope.
    """

    empirical: Float[np.ndarray, " n"]
    model: Float[np.ndarray, " n"]
    lower: Float[np.ndarray, " n"]
    upper: Float[np.ndarray, " n"]

    @property
    def outside(self) -> int:
        """How many points lie outside the envelope."""
        return int(np.sum((self.model < self.lower) | (self.model > self.upper)))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``outside`` is derived, for readers of the JSON)."""
        return {
            "empirical": _floats(self.empirical),
            "model": _floats(self.model),
            "lower": _floats(self.lower),
            "upper": _floats(self.upper),
            "outside": self.outside,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ProbabilityPlot:
        """Inverse of `to_dict`."""
        return cls(*(_array(d[k]) for k in ("empirical", "model", "lower", "upper")))


@dataclass(frozen=True, eq=False)
class QuantilePlot:
    """Quantile plot: sorted maxima against the model quantiles at their plotting positions.

    Attributes:
        model: fitted quantiles at ``i / (n + 1)``.
        empirical: the sorted maxima.
        lower: lower edge of the pointwise envelope of the i-th smallest maximum: the fitted
            quantile function at the probability plot's envelope, so that a point leaves one
            plot's envelope exactly when it leaves the other's.
        upper: upper edge of the envelope.
    """

    model: Float[np.ndarray, " n"]
    empirical: Float[np.ndarray, " n"]
    lower: Float[np.ndarray, " n"]
    upper: Float[np.ndarray, " n"]

    @property
    def outside(self) -> int:
        """How many sorted maxima lie outside the envelope."""
        return int(np.sum((self.empirical < self.lower) | (self.empirical > self.upper)))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``outside`` is derived, for readers of the JSON)."""
        return {
            "model": _floats(self.model),
            "empirical": _floats(self.empirical),
            "lower": _floats(self.lower),
            "upper": _floats(self.upper),
            "outside": self.outside,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> QuantilePlot:
        """Inverse of `to_dict`."""
        return cls(*(_array(d[k]) for k in ("model", "empirical", "lower", "upper")))


@dataclass(frozen=True, eq=False)
class ReturnLevelPlot:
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

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "periods": _floats(self.periods),
            "level": _floats(self.level),
            "lower": _floats(self.lower),
            "upper": _floats(self.upper),
            "empirical_periods": _floats(self.empirical_periods),
            "empirical_levels": _floats(self.empirical_levels),
            "refits": self.refits,
            "irregular": self.irregular,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ReturnLevelPlot:
        """Inverse of `to_dict`."""
        return cls(
            periods=_array(d["periods"]),
            level=_array(d["level"]),
            lower=_array(d["lower"]),
            upper=_array(d["upper"]),
            empirical_periods=_array(d["empirical_periods"]),
            empirical_levels=_array(d["empirical_levels"]),
            refits=int(d["refits"]),
            irregular=int(d["irregular"]),
        )


@dataclass(frozen=True, eq=False)
class BoundProfile:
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

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (inf uses Python's JSON extensions)."""
        return {
            "values": _floats(self.values),
            "deviance": _floats(self.deviance),
            "cut": self.cut,
            "estimate": self.estimate,
            "bound": self.bound,
            "content": self.content,
            "confidence": self.confidence,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BoundProfile:
        """Inverse of `to_dict`."""
        return cls(
            values=_array(d["values"]),
            deviance=_array(d["deviance"]),
            cut=float(d["cut"]),
            estimate=float(d["estimate"]),
            bound=float(d["bound"]),
            content=float(d["content"]),
            confidence=float(d["confidence"]),
        )


@dataclass(frozen=True, eq=False)
class GEVDiagnostics:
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

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``json.dumps`` works; inf uses Python's JSON extensions)."""
        return {
            "params": list(self.params),
            "n": self.n,
            "band": self.band,
            "simulations": self.simulations,
            "probability": self.probability.to_dict(),
            "quantile": self.quantile.to_dict(),
            "return_level": self.return_level.to_dict(),
            "profile": self.profile.to_dict(),
            "warnings": list(self.warnings),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GEVDiagnostics:
        """Inverse of `to_dict`."""
        p = d["params"]
        return cls(
            params=(float(p[0]), float(p[1]), float(p[2])),
            n=int(d["n"]),
            band=float(d["band"]),
            simulations=int(d["simulations"]),
            probability=ProbabilityPlot.from_dict(d["probability"]),
            quantile=QuantilePlot.from_dict(d["quantile"]),
            return_level=ReturnLevelPlot.from_dict(d["return_level"]),
            profile=BoundProfile.from_dict(d["profile"]),
            warnings=tuple(str(w) for w in d.get("warnings", ())),
        )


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
        >>> from assay.certify.gev import fit_gev, gev_sample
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
        quantile=QuantilePlot(fit.quantile(positions), x, q_band[0], q_band[1]),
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


# --------------------------------------------------------------------------------------------
# Anderson-Darling
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ADTest:
    """Anderson-Darling test of held-out maxima against a fully specified fitted GEV.

    Attributes:
        statistic: ``A^2`` (``inf`` when a held-out maximum lies outside the fitted support).
        p_value: P(A^2 >= statistic) for n values of the fitted GEV taken as exact.
        n: number of held-out maxima.
        params: the (mu, sigma, xi) tested against.
        alpha: significance level.
        rejected: whether the p-value (``p_value_refit`` when there is one, else ``p_value``)
            is below ``alpha``.
        outside: held-out maxima outside the fitted support (impossible under the fit).
        conclusion: what the result means, in words.
        p_value_refit: the p-value calibrated by a parametric bootstrap with refits (which
            counts the fit's own estimation error), or None when not asked for.
        refits: regular bootstrap refits behind ``p_value_refit`` (0 without it).
    """

    statistic: float
    p_value: float
    n: int
    params: tuple[float, float, float]
    alpha: float
    rejected: bool
    outside: int
    conclusion: str
    p_value_refit: float | None = None
    refits: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (inf uses Python's JSON extensions)."""
        return {
            "statistic": self.statistic,
            "p_value": self.p_value,
            "n": self.n,
            "params": list(self.params),
            "alpha": self.alpha,
            "rejected": self.rejected,
            "outside": self.outside,
            "conclusion": self.conclusion,
            "p_value_refit": self.p_value_refit,
            "refits": self.refits,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ADTest:
        """Inverse of `to_dict`."""
        p = d["params"]
        return cls(
            statistic=float(d["statistic"]),
            p_value=float(d["p_value"]),
            n=int(d["n"]),
            params=(float(p[0]), float(p[1]), float(p[2])),
            alpha=float(d["alpha"]),
            rejected=bool(d["rejected"]),
            outside=int(d["outside"]),
            conclusion=str(d["conclusion"]),
            p_value_refit=None if d.get("p_value_refit") is None else float(d["p_value_refit"]),
            refits=int(d.get("refits", 0)),
        )


def _a2(x: Array, params: Array) -> tuple[Array, Array]:
    """A^2 of data against GEV(params) from log F and log(1 - F) computed directly, and the
    number of points outside the support."""
    mu, sigma, xi = params[0], params[1], params[2]
    y, inside = _log1p_over((jnp.sort(x) - mu) / sigma, xi)
    t = jnp.exp(-jnp.where(inside, y, 0.0))  # -log F inside the support
    log_f = jnp.where(inside, -t, jnp.where(xi < 0.0, 0.0, -jnp.inf))
    log_s = jnp.where(inside, jnp.log(-jnp.expm1(-t)), jnp.where(xi < 0.0, -jnp.inf, 0.0))
    n = x.shape[0]
    weights = 2.0 * jnp.arange(1, n + 1, dtype=x.dtype) - 1.0
    a2 = -n - jnp.sum(weights * (log_f + log_s[::-1])) / n
    return a2, jnp.sum(~inside)


@functools.cache
def _ad_statistic() -> Any:
    """Compiled `_a2` of one sample."""
    return jax.jit(_a2)


@functools.cache
def _ad_statistics() -> Any:
    """Compiled `_a2` of each row of a (B, n) array against its own parameters (B, 3)."""
    return jax.jit(jax.vmap(lambda x, params: _a2(x, params)[0]))


def _ad_cdf_asymptotic(z: float) -> float:
    """Limiting CDF of A^2 (Marsaglia & Marsaglia 2004, ``ADinf``; error below 2e-6)."""
    if z <= 0.0:
        return 0.0
    if z < 2.0:
        poly = (
            2.00012
            + (0.247105 - (0.0649821 - (0.0347962 - (0.0116720 - 0.00168691 * z) * z) * z) * z) * z
        )
        return math.exp(-1.2337141 / z) / math.sqrt(z) * poly
    inner = 1.0776 - (2.30695 - (0.43424 - (0.082433 - (0.008056 - 0.0003146 * z) * z) * z) * z) * z
    return math.exp(-math.exp(inner))


def _ad_upper_asymptotic(z: float) -> float:
    """1 - ADinf(z), without cancellation in the far tail."""
    if z < 2.0:
        return 1.0 - _ad_cdf_asymptotic(z)
    inner = 1.0776 - (2.30695 - (0.43424 - (0.082433 - (0.008056 - 0.0003146 * z) * z) * z) * z) * z
    return -math.expm1(-math.exp(inner))


def _ad_errfix(n: int, x: float) -> float:
    """Marsaglia & Marsaglia's (2004) correction of ADinf for n values (``errfix``)."""
    c = 0.01265 + 0.1757 / n
    if x < c:
        t = x / c
        g1 = math.sqrt(t) * (1.0 - t) * (49.0 * t - 102.0)
        return g1 * (0.0037 / n**2 + 0.00078 / n + 0.00006) / n
    if x < 0.8:
        t = (x - c) / (0.8 - c)
        g2 = -0.00022633 + (6.54034 - (14.6538 - (14.458 - (8.259 - 1.91864 * t) * t) * t) * t) * t
        return g2 * (0.04213 + 0.01365 / n) / n
    g3 = (
        -130.2137 + (745.2337 - (1705.091 - (1950.646 - (1116.360 - 255.7844 * x) * x) * x) * x) * x
    )
    return g3 / n


def _ad_pvalue(a2: float, n: int) -> float:
    """P(A^2 >= a2) for n uniforms (Marsaglia & Marsaglia 2004: ADinf + errfix)."""
    if not math.isfinite(a2):
        return 0.0
    x = _ad_cdf_asymptotic(a2)
    p = _ad_upper_asymptotic(a2) - _ad_errfix(n, x)
    return min(1.0, max(0.0, p))


def anderson_darling(
    fit: GEVFit,
    heldout: ArrayLike,
    *,
    alpha: float = 0.05,
    key: Key | None = None,
    simulations: int = 1000,
) -> ADTest:
    """Anderson-Darling test of held-out block maxima against the fitted GEV.

    ``A^2 = -n - (1/n) sum_i (2i - 1) [log F(x_(i)) + log(1 - F(x_(n+1-i)))]`` weighs
    departures in the tails by ``1 / (F (1 - F))``, so it sees a wrong upper tail (where the
    bound is) that the KS tests miss. The fit did not see the held-out maxima, so the fitted
    GEV is a fully specified null (case 0 of Stephens 1974) and the p-value is that of ``A^2``
    for n uniforms: Marsaglia & Marsaglia's (2004) limiting distribution with their finite-n
    correction (error about 1e-5). A held-out maximum outside the fitted support (above a
    bounded fit's end point) gives ``A^2 = inf`` and p-value 0.

    That p-value takes the fitted GEV as exact, and it is not: its estimation error adds to the
    held-out maxima's departure from it, so on GEV data ``p_value`` falls below 0.05 more often
    than 5% of the time, the more so the more held-out maxima there are for the maxima fitted.
    Measured here (GEV maxima, 200 fitted, 300 repetitions): 8% with 50 held out, 19% with 200.
    Given a ``key``, ``p_value_refit`` counts that error by a parametric bootstrap: samples of
    the fitted size and of the held-out size are drawn from the fit, the first refitted
    (`fit_gev_batch`) and ``A^2`` of the second against the refit computed; the p-value is the
    fraction of those at least as large as the observed ``A^2``. ``rejected`` then uses it.

    Args:
        fit: a GEV fit NOT including ``heldout`` (MLE or Bayes without a key: its point
            estimate is tested; with a key, MLE only, since the refits are MLE).
        heldout: 1-D held-out block maxima, at least 5, finite.
        alpha: significance level, in (0, 1).
        key: JAX random key for the calibrated p-value; None for the fully specified one only.
        simulations: bootstrap samples for the calibrated p-value, at least 20.

    Returns:
        An `ADTest`.

    Raises:
        ValueError: bad held-out maxima, alpha or simulations, or a key with a Bayesian fit.

    Example:
        >>> from assay.certify.gev import fit_gev, gev_sample
        >>> x = np.asarray(gev_sample(jax.random.key(2), 0.0, 1.0, -0.1, (400,)))
        >>> fit = fit_gev(x[:200])
        >>> anderson_darling(fit, x[200:]).rejected
        False
        >>> test = anderson_darling(fit, x[200:], key=jax.random.key(3), simulations=250)
        >>> test.p_value_refit > 0.05, test.refits
        (True, 250)
    """
    if not isinstance(fit, GEVFit):
        raise ValueError(f"fit must be a GEVFit from fit_gev, got {type(fit).__name__}")
    x = np.asarray(heldout)
    if x.ndim != 1 or x.size < 5:
        raise ValueError(
            f"heldout must be a 1-D array of at least 5 block maxima, got shape {x.shape}"
        )
    if not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)):
        raise ValueError(f"heldout must be numeric, got dtype {x.dtype}")
    x = x.astype(np.float64)
    bad = np.flatnonzero(~np.isfinite(x))
    if bad.size:
        raise ValueError(
            f"heldout must be finite; {bad.size} of {x.size} values are NaN or inf (first at "
            f"index {bad[0]}): drop the failed blocks before testing"
        )
    if not (0.0 < alpha < 1.0):
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
    if key is not None:
        _check_key(key)
        if fit.method != "mle":
            raise ValueError(
                "the calibrated p-value refits by maximum likelihood, so it needs an MLE fit, got "
                f"method={fit.method!r}; use fit_gev(fit.data), or no key"
            )
        if not isinstance(simulations, int) or simulations < 20:
            raise ValueError(f"simulations must be an integer >= 20, got {simulations!r}")
    params = (float(fit.mu), float(fit.sigma), float(fit.xi))
    with jax.enable_x64(True):
        a2, outside = _ad_statistic()(jnp.asarray(x), jnp.asarray(params))
        a2, outside = float(a2), int(outside)
    p = _ad_pvalue(a2, x.size)
    p_refit, refits = None, 0
    if key is not None:
        p_refit, refits = _ad_refit_pvalue(fit, a2, x.size, key, simulations)
    rejected = bool((p if p_refit is None else p_refit) < alpha)
    if outside:
        conclusion = (
            f"Reject: {outside} of {x.size} held-out maxima lie outside the fitted GEV's support "
            "(impossible under the fit); the fitted tail is wrong"
        )
    elif rejected:
        conclusion = (
            f"Reject at {alpha:g}: the held-out maxima do not follow the fitted GEV "
            "(Anderson-Darling weighs the tails); the fit or the bound may be wrong"
        )
    else:
        conclusion = f"No evidence at {alpha:g} that the held-out maxima depart from the fitted GEV"
    return ADTest(
        statistic=a2,
        p_value=p,
        n=int(x.size),
        params=params,
        alpha=float(alpha),
        rejected=rejected,
        outside=outside,
        conclusion=conclusion,
        p_value_refit=p_refit,
        refits=refits,
    )


def _ad_refit_pvalue(
    fit: GEVFit, a2: float, n: int, key: Key, simulations: int
) -> tuple[float, int]:
    """Parametric-bootstrap p-value of A^2 that counts the fit's estimation error."""
    params = jnp.asarray([fit.mu, fit.sigma, fit.xi])
    with jax.enable_x64(True):
        fitted = np.asarray(_simulate()(jax.random.fold_in(key, 0), params, simulations, fit.n))
        held = _simulate()(jax.random.fold_in(key, 1), params, simulations, n)
    theta, keep = _refit(fitted)
    with jax.enable_x64(True):
        a2s = np.asarray(_ad_statistics()(held, jnp.asarray(theta)))[keep]
    return float((1 + np.sum(a2s >= a2)) / (1 + a2s.size)), int(a2s.size)


# --------------------------------------------------------------------------------------------
# Block-size stability
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StabilityRow:
    """One quantity compared between the block-size-n fit's prediction and the 2n fit.

    Attributes:
        name: ``"xi"`` or ``"quantile"`` (the ``content`` quantile of the 2n maximum).
        predicted: the value predicted by the block-size-n fit.
        predicted_interval: its Wald interval at the stability's ``confidence``.
        observed: the value estimated by the fit to the merged (2n) maxima.
        observed_interval: its Wald interval at ``confidence``.
        difference: ``observed - predicted``.
        se: standard error of the difference (both fits' joint sandwich covariance).
        p_value: two-sided Wald p-value of the difference.
        agree: whether ``p_value >= (1 - confidence) / 2`` (Bonferroni over the two rows).
    """

    name: str
    predicted: float
    predicted_interval: tuple[float, float]
    observed: float
    observed_interval: tuple[float, float]
    difference: float
    se: float
    p_value: float
    agree: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "name": self.name,
            "predicted": self.predicted,
            "predicted_interval": list(self.predicted_interval),
            "observed": self.observed,
            "observed_interval": list(self.observed_interval),
            "difference": self.difference,
            "se": self.se,
            "p_value": self.p_value,
            "agree": self.agree,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StabilityRow:
        """Inverse of `to_dict`."""
        pi, oi = d["predicted_interval"], d["observed_interval"]
        return cls(
            name=str(d["name"]),
            predicted=float(d["predicted"]),
            predicted_interval=(float(pi[0]), float(pi[1])),
            observed=float(d["observed"]),
            observed_interval=(float(oi[0]), float(oi[1])),
            difference=float(d["difference"]),
            se=float(d["se"]),
            p_value=float(d["p_value"]),
            agree=bool(d["agree"]),
        )


@dataclass(frozen=True)
class Stability:
    """Whether a GEV fit survives doubling the block size.

    Attributes:
        rows: the comparisons of (xi, the ``content`` quantile).
        stable: whether both agree.
        n: maxima used (an odd last one is dropped so that they pair up).
        merged: maxima of pairs of consecutive blocks, ``n / 2``.
        params: (mu, sigma, xi) of the block-size-n fit.
        predicted_params: the GEV of the maximum of two blocks implied by ``params``.
        merged_params: (mu, sigma, xi) of the fit to the merged maxima.
        content: the quantile's probability.
        confidence: level of the intervals; a false warning on GEV data has probability
            about ``1 - confidence``.
        warnings: the sentence to show when not stable; empty when stable.
    """

    rows: tuple[StabilityRow, StabilityRow]
    stable: bool
    n: int
    merged: int
    params: tuple[float, float, float]
    predicted_params: tuple[float, float, float]
    merged_params: tuple[float, float, float]
    content: float
    confidence: float
    warnings: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "rows": [r.to_dict() for r in self.rows],
            "stable": self.stable,
            "n": self.n,
            "merged": self.merged,
            "params": list(self.params),
            "predicted_params": list(self.predicted_params),
            "merged_params": list(self.merged_params),
            "content": self.content,
            "confidence": self.confidence,
            "warnings": list(self.warnings),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Stability:
        """Inverse of `to_dict`."""

        def triple(v: Any) -> tuple[float, float, float]:
            return (float(v[0]), float(v[1]), float(v[2]))

        rows = d["rows"]
        return cls(
            rows=(StabilityRow.from_dict(rows[0]), StabilityRow.from_dict(rows[1])),
            stable=bool(d["stable"]),
            n=int(d["n"]),
            merged=int(d["merged"]),
            params=triple(d["params"]),
            predicted_params=triple(d["predicted_params"]),
            merged_params=triple(d["merged_params"]),
            content=float(d["content"]),
            confidence=float(d["confidence"]),
            warnings=tuple(str(w) for w in d.get("warnings", ())),
        )


def _doubled(mu: Array, sigma: Array, xi: Array) -> tuple[Array, Array, Array]:
    """GEV of the maximum of two independent GEV(mu, sigma, xi) variables.

    ``F^2`` is GEV(mu + sigma (2^xi - 1) / xi, sigma 2^xi, xi); ``(2^xi - 1) / xi`` is
    ``expm1(xi log 2) / xi`` (-> log 2 at the Gumbel limit).
    """
    log2 = jnp.log(jnp.asarray(2.0, dtype=mu.dtype))
    return mu + sigma * _expm1_over(log2, xi), sigma * jnp.exp(xi * log2), xi


def _logpdf_theta(theta: Array, x: Array) -> Array:
    return gev_logpdf(x, theta[0], theta[1], theta[2])


@functools.cache
def _scores() -> Any:
    """Compiled: the score (gradient in (mu, sigma, xi)) of the log density at each point."""
    return jax.jit(jax.vmap(jax.grad(_logpdf_theta), in_axes=(None, 0)))


def _sandwich_pieces(
    t1: np.ndarray, t2: np.ndarray, pairs: np.ndarray, merged: np.ndarray
) -> tuple[np.ndarray, ...]:
    """Per-pair scores and observed information of both fits.

    The data are padded as the fits pad them (`gev_likelihood._padded`), so the compiled score
    and the fits' own compiled Hessian are reused across sample sizes of one bucket.
    """
    m = merged.size
    with jax.enable_x64(True):
        x1, x2 = _padded(pairs.reshape(-1)), _padded(merged)
        s1 = np.asarray(_scores()(jnp.asarray(t1), x1[0]))[: 2 * m]
        s2 = np.asarray(_scores()(jnp.asarray(t2), x2[0]))[:m]
        h1 = np.asarray(_nll_hess(jnp.asarray(t1), x1))
        h2 = np.asarray(_nll_hess(jnp.asarray(t2), x2))
    return s1[0::2] + s1[1::2], s2, h1, h2


@functools.cache
def _quantity_gradients() -> Any:
    """Compiled: the compared quantities of (theta1, theta2) and their gradients."""

    def predicted(t1: Array, content: Array) -> Array:
        return jnp.stack([t1[2], gev_quantile(jnp.sqrt(content), t1[0], t1[1], t1[2])])

    def observed(t2: Array, content: Array) -> Array:
        return jnp.stack([t2[2], gev_quantile(content, t2[0], t2[1], t2[2])])

    def run(t1: Array, t2: Array, content: Array) -> tuple[Array, ...]:
        return (
            predicted(t1, content),
            jax.jacfwd(predicted)(t1, content),
            observed(t2, content),
            jax.jacfwd(observed)(t2, content),
            jnp.stack(_doubled(t1[0], t1[1], t1[2])),
        )

    return jax.jit(run)


def _joint_covariance(s1: np.ndarray, s2: np.ndarray, h1: np.ndarray, h2: np.ndarray) -> Any:
    """Sandwich covariance of the stacked estimates (theta1, theta2), or None if singular.

    Both fits solve estimating equations that are sums over the same pairs of blocks, so the
    pair-level scores give the cross-covariance: ``A^-1 B A^-T`` with A the block-diagonal
    observed information (``h1``, ``h2``: Hessians of the negative log-likelihoods) and B the
    outer products of the stacked pair scores.
    """
    a = np.zeros((6, 6))
    a[:3, :3], a[3:, 3:] = h1, h2
    if not (np.all(np.isfinite(a)) and np.all(np.linalg.eigvalsh(a[:3, :3]) > 0.0)):
        return None
    if not np.all(np.linalg.eigvalsh(a[3:, 3:]) > 0.0):
        return None
    scores = np.concatenate([s1, s2], axis=1)
    if not np.all(np.isfinite(scores)):
        return None
    a_inv = np.linalg.inv(a)
    return a_inv @ (scores.T @ scores) @ a_inv.T


def block_size_stability(
    maxima: ArrayLike, *, content: float = 0.97, confidence: float = 0.97
) -> Stability:
    """Check that a GEV fit of block maxima predicts the fit at twice the block size.

    Pairs of consecutive maxima are merged (the maximum of each pair is the maximum of a block
    twice as large). If the block-size-n maxima follow GEV(mu, sigma, xi), the merged ones follow
    GEV(mu + sigma (2^xi - 1)/xi, sigma 2^xi, xi): the same xi, and a ``content`` quantile equal
    to the n fit's ``sqrt(content)`` quantile. Both are compared with the fit of the merged
    maxima by a Wald test of the difference, whose standard error comes from the joint
    (sandwich) covariance of the two fits (they share the data, so their estimates are
    correlated). The fits agree on a quantity when the Wald interval of the difference at level
    ``1 - (1 - confidence) / 2`` holds 0 (Bonferroni over the two quantities), so on GEV data a
    false warning has probability about ``1 - confidence``: at the default 0.97, measured here
    over 150 GEV samples each, 4.7% with 40 maxima, 3.3% with 100 (5.3% for xi = 0.2), 1-3%
    with 200 and 400 (the Wald test of xi runs slightly liberal for few maxima). The per-fit
    intervals are Wald intervals at ``confidence``, for display.

    Blocks too small for the GEV (the maximum of a few heavy-tailed draws, say) fit different
    shapes at the two sizes; then ``stable`` is False with a warning.

    Args:
        maxima: 1-D block maxima in block order, at least 20 (so 10 merged), finite.
        content: probability of the compared quantile, in (0, 1).
        confidence: level of the comparison, in (0, 1).

    Returns:
        A `Stability`.

    Raises:
        ValueError: too few maxima to merge, non-finite maxima, or an argument out of range.

    Example:
        >>> from assay.certify.gev import gev_sample
        >>> x = np.asarray(gev_sample(jax.random.key(0), 0.0, 1.0, -0.1, (400,)))
        >>> block_size_stability(x).stable
        True
    """
    x = np.asarray(maxima)
    if x.ndim != 1:
        raise ValueError(f"maxima must be a 1-D array in block order, got shape {x.shape}")
    if not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)):
        raise ValueError(f"maxima must be numeric, got dtype {x.dtype}")
    if x.size < 20:
        raise ValueError(
            f"need at least 20 block maxima to merge pairs of blocks into 10 maxima of twice "
            f"the block size (the fewest a GEV is fitted to), got {x.size}"
        )
    x = x.astype(np.float64)
    bad = np.flatnonzero(~np.isfinite(x))
    if bad.size:
        raise ValueError(
            f"maxima must be finite; {bad.size} values are NaN or inf (first at index {bad[0]})"
        )
    if not (0.0 < content < 1.0):
        raise ValueError(f"content must be in (0, 1), got {content!r}")
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")

    m = x.size // 2
    pairs = x[: 2 * m].reshape(m, 2)
    merged = pairs.max(axis=1)
    fit1 = fit_gev(pairs.reshape(-1))
    fit2 = fit_gev(merged)
    t1 = np.array([fit1.mu, fit1.sigma, fit1.xi])
    t2 = np.array([fit2.mu, fit2.sigma, fit2.xi])
    s1, s2, h1, h2 = _sandwich_pieces(t1, t2, pairs, merged)
    with jax.enable_x64(True):
        pred, g1, obs, g2, doubled = (
            np.asarray(a)
            for a in _quantity_gradients()(jnp.asarray(t1), jnp.asarray(t2), jnp.asarray(content))
        )
    cov = _joint_covariance(s1, s2, h1, h2)
    z_show = float(scipy.stats.norm.ppf(0.5 + confidence / 2.0))
    alpha_each = (1.0 - confidence) / 2.0
    rows = []
    for i, name in enumerate(("xi", "quantile")):
        if cov is None:
            sd1 = sd2 = se = math.nan
        else:
            g = np.concatenate([-g1[i], g2[i]])
            sd1 = math.sqrt(max(float(g1[i] @ cov[:3, :3] @ g1[i]), 0.0))
            sd2 = math.sqrt(max(float(g2[i] @ cov[3:, 3:] @ g2[i]), 0.0))
            se = math.sqrt(max(float(g @ cov @ g), 0.0))
        diff = float(obs[i] - pred[i])
        p = float(2.0 * scipy.stats.norm.sf(abs(diff) / se)) if se > 0.0 else math.nan
        rows.append(
            StabilityRow(
                name=name,
                predicted=float(pred[i]),
                predicted_interval=(float(pred[i] - z_show * sd1), float(pred[i] + z_show * sd1)),
                observed=float(obs[i]),
                observed_interval=(float(obs[i] - z_show * sd2), float(obs[i] + z_show * sd2)),
                difference=diff,
                se=se,
                p_value=p,
                agree=bool(p >= alpha_each),
            )
        )
    xi_row, q_row = rows
    warnings = []
    pct = f"{100 * confidence:g}%"
    if cov is None:
        warnings.append(
            "The fits at block sizes n and 2n could not be compared (the likelihood has no "
            "regular maximum at one of them): the block size may be too small for the GEV; "
            "use larger blocks."
        )
    else:
        disagree = [r for r in rows if not r.agree]
        if disagree:
            what = " and ".join(
                f"{'xi' if r.name == 'xi' else f'the {100 * content:g}% quantile'} "
                f"({r.predicted:.3g} predicted, {r.observed:.3g} fitted)"
                for r in disagree
            )
            warnings.append(
                f"Merging pairs of blocks changes {what} beyond their {pct} intervals: the block "
                "size may be too small for the GEV; use larger blocks (more simulations per "
                "block) before trusting the bound."
            )
    return Stability(
        rows=(xi_row, q_row),
        stable=not warnings,
        n=2 * m,
        merged=m,
        params=(float(t1[0]), float(t1[1]), float(t1[2])),
        predicted_params=(float(doubled[0]), float(doubled[1]), float(doubled[2])),
        merged_params=(float(t2[0]), float(t2[1]), float(t2[2])),
        content=float(content),
        confidence=float(confidence),
        warnings=tuple(warnings),
    )
