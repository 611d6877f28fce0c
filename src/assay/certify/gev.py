"""Fitting the generalized extreme value (GEV) distribution to block maxima: `fit_gev`.

The GEV itself (density, distribution function, quantile, sampling: Coles' sign convention,
``xi < 0`` a bounded upper tail) is `assay.certify.gev_distribution`; the fit, a `GEVFit` with
its tolerance bounds, is `assay.certify.gev_fit`. `fit_gev` fits by maximum likelihood (`MLE`,
`assay.certify.gev_mle`, with profile-likelihood bounds from `assay.certify.gev_profile`) or by
a Bayesian posterior (`Bayes`, NumPyro NUTS, `assay.certify.gev_bayes`). All fitting runs in
float64 inside a ``jax.enable_x64(True)`` context, whatever the global setting, and leaves the
global setting alone.

Every name of the fitting modules that their users need is importable from here; the
distribution's functions from `assay.certify.gev_distribution` (or `assay.certify`).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from jaxtyping import ArrayLike

from assay._types import Key
from assay.certify.fit_methods import FIT_METHODS, MLE, Bayes, FitMethod, choose_fit_method
from assay.certify.gev_bayes import _fit_bayes
from assay.certify.gev_fit import GEVFit, Rule, order_statistic_index
from assay.certify.gev_mle import _fit_mle

__all__ = [
    "FIT_METHODS",
    "MLE",
    "Bayes",
    "FitMethod",
    "GEVFit",
    "Rule",
    "choose_fit_method",
    "fit_gev",
    "order_statistic_index",
]


def _validate(data: Any) -> np.ndarray:
    arr = np.asarray(data)
    if arr.ndim != 1:
        raise ValueError(
            f"data must be a 1-D array of block maxima, got an array of shape {arr.shape}"
        )
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"data must be numeric, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if arr.size < 10:
        raise ValueError(f"need at least 10 block maxima to fit a GEV, got {arr.size}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ValueError(
            f"data must be finite; {bad.size} values are NaN or inf (first at index {bad[0]})"
        )
    if np.ptp(arr) == 0.0:
        raise ValueError(
            f"data are constant (all {arr.size} values equal {arr[0]!r}); a GEV cannot be fitted "
            "to constant maxima: the metric may not vary, or the blocks may be too small"
        )
    return arr


def fit_gev(
    data: ArrayLike,
    method: FitMethod | Literal["mle", "bayes"] = "mle",
    *,
    key: Key | None = None,
    chains: int | None = None,
    warmup: int | None = None,
    draws: int | None = None,
) -> GEVFit:
    """Fit a GEV distribution to block maxima.

    ``MLE()`` (``"mle"``): maximum likelihood by L-BFGS-B on (mu, log sigma, xi) of the
    standardized data, started from Hosking's probability-weighted-moment estimates with Gumbel
    fall-back starts, shape searched in [-1, 2]; standard errors from the inverse Hessian in
    (mu, sigma, xi).

    ``Bayes(...)`` (``"bayes"``: ``Bayes()``): NumPyro NUTS on the standardized data
    ``z = (x - mean) / sd`` with weakly informative priors mu_z ~ N(0, 10), log sigma_z ~ N(0, 2),
    xi ~ N(0, 0.5) (in data units: mu ~ N(mean, 10 sd), log sigma ~ N(log sd, 2)); chains start
    near the MLE. Point estimates are posterior medians; warnings are raised for R-hat > 1.01,
    more than 1% divergent transitions or fewer than 100 effective draws per chain.

    Args:
        data: 1-D block maxima, at least 10 finite values, not all equal.
        method: a method value (`MLE()`, `Bayes(chains=..., warmup=..., draws=...)`) or its
            name, ``"mle"`` or ``"bayes"`` (see `choose_fit_method`).
        key: JAX random key; required by a method that `needs_key` (Bayes), unused by MLE.
        chains: NUTS chains, with ``"bayes"`` (None: `Bayes`'s default, 4).
        warmup: NUTS warm-up iterations per chain, with ``"bayes"`` (None: 1000).
        draws: NUTS draws kept per chain, with ``"bayes"`` (None: 2000).

    Returns:
        A `GEVFit`.

    Raises:
        ValueError: bad data, an unknown method, an option the method does not take, or a
            Bayesian fit without a key.

    Example:
        >>> from assay.certify.gev_distribution import gev_sample
        >>> x = np.asarray(gev_sample(jax.random.key(0), 3.0, 0.5, 0.1, (500,)))
        >>> fit = fit_gev(x)
        >>> abs(fit.mu - 3.0) < 4 * fit.se_mu
        True
        >>> fit_gev(x, MLE()).mu == fit.mu
        True
    """
    chosen = choose_fit_method(method, chains=chains, warmup=warmup, draws=draws)
    x = _validate(data)
    if chosen.needs_key and key is None:
        raise ValueError(f"method={chosen.name!r} needs a random key, e.g. key=jax.random.key(0)")
    if isinstance(chosen, Bayes):
        assert key is not None  # needs_key
        return _fit_bayes(x, key, chosen)
    return _fit_mle(x)
