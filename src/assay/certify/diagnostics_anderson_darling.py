"""The Anderson-Darling test of held-out block maxima against a fitted GEV.

`anderson_darling` tests maxima the fit did not see against the fitted GEV taken as fully
specified (Marsaglia & Marsaglia's 2004 p-value of ``A^2`` for n uniforms), and, given a key,
calibrates the p-value by a parametric bootstrap with refits, which counts the fit's own
estimation error (`ADTest`). It weighs the tails, where a certificate lives, more than the KS
tests of `assay.certify.soundness` do.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from assay._types import Key
from assay.certify.diagnostics_panels import _check_key, _refit, _simulate
from assay.certify.gev import GEVFit
from assay.certify.gev_distribution import _log1p_over
from assay.certify.records import Record

__all__ = ["ADTest", "anderson_darling"]


@dataclass(frozen=True)
class ADTest(Record):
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
        >>> from assay.certify.gev import fit_gev
        >>> from assay.certify.gev_distribution import gev_sample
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
