"""The maximum-likelihood GEV fit (`MLE`): the optimum, the observed information, warnings.

Bounds and intervals of the fit come from its profile likelihood (`assay.certify.gev_profile`).
"""

from __future__ import annotations

import logging
import math

import jax
import jax.numpy as jnp
import numpy as np

from assay.certify.fit_methods import MLE
from assay.certify.gev_fit import GEVFit
from assay.certify.gev_likelihood import (
    _XI_BOUNDS,
    _gumbel_start,
    _lmoment_start,
    _minimize,
    _nll_hess,
    _nll_natural,
    _nll_vg,
    _padded,
    _standardize,
)

logger = logging.getLogger(__name__)


def _mle_standardized(z: np.ndarray) -> tuple[np.ndarray, float, list[str]]:
    """MLE on standardized data: theta = (mu, log sigma, xi), nll, warnings."""
    zj = _padded(z)
    pwm = _lmoment_start(z)
    gum = _gumbel_start(z)
    starts = [pwm, gum, np.array([gum[0], gum[1], 0.1]), np.array([gum[0], gum[1], -0.1])]
    bounds = [(None, None), (None, None), _XI_BOUNDS]
    res = _minimize(_nll_vg, starts, bounds, zj)
    if res is None:
        raise ValueError("GEV maximum likelihood failed from every starting value")
    warnings = []
    if not res.success:
        logger.info("L-BFGS-B reported %s; result kept (best of all starts)", res.message)
    xi = float(res.x[2])
    if xi <= _XI_BOUNDS[0] + 1e-6 or xi >= _XI_BOUNDS[1] - 1e-6:
        warnings.append(
            f"The shape estimate xi = {xi:.3g} sits on the search limit {_XI_BOUNDS}; "
            "the fit is not a regular maximum and its standard errors are unreliable."
        )
    return np.asarray(res.x, dtype=np.float64), float(res.fun), warnings


def _fit_mle(x: np.ndarray) -> GEVFit:
    """The maximum-likelihood fit of the maxima `x` (validated by `fit_gev`)."""
    loc, scale = _standardize(x)
    z = (x - loc) / scale
    with jax.enable_x64(True):
        theta, nll_z, warnings = _mle_standardized(z)
        mu, sigma, xi = loc + scale * theta[0], scale * math.exp(theta[1]), float(theta[2])
        params = jnp.asarray([mu, sigma, xi])
        xj = _padded(x)
        nll = float(_nll_natural(params, xj))
        hess = np.asarray(_nll_hess(params, xj))
        grad_norm = float(np.max(np.abs(np.asarray(_nll_vg(jnp.asarray(theta), _padded(z))[1]))))
    try:
        cov = np.linalg.inv(hess)
        ok = bool(np.all(np.linalg.eigvalsh(hess) > 0))
    except np.linalg.LinAlgError:
        cov, ok = np.full((3, 3), np.nan), False
    if not ok:
        warnings.append(
            "The observed information (Hessian) is not positive definite at the estimate; "
            "standard errors are not available."
        )
        cov = np.full((3, 3), np.nan)
    if xi < -0.5:
        warnings.append(
            f"xi = {xi:.3g} < -0.5: maximum likelihood is not regular there (Smith 1985), so "
            "standard errors and normal-approximation levels are unreliable; prefer the "
            "profile-likelihood or Bayesian bound."
        )
    se = np.sqrt(np.diag(cov))
    return GEVFit(
        method=MLE.name,
        mu=float(mu),
        sigma=float(sigma),
        xi=xi,
        se_mu=float(se[0]),
        se_sigma=float(se[1]),
        se_xi=float(se[2]),
        nll=nll,
        n=int(x.size),
        data=x,
        samples=None,
        cov=cov,
        diagnostics={"max_abs_grad_standardized": grad_norm, "nll_standardized": nll_z},
        warnings=tuple(warnings),
    )
