"""Profile likelihood of a maximum-likelihood GEV fit: of a quantile, or of the end point.

The profile of a quantity v is the smallest negative log-likelihood among the parameters with
that value of v; where it rises ``crit`` above its minimum is a confidence limit of v (Coles
2001, sec. 2.6.6). Profiles run on the fit's standardized data, as the fits do
(`assay.certify.gev_likelihood`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize
from jaxtyping import Array

from assay.certify.gev_distribution import (
    _expm1_over,
    _gev_np,
    gev_endpoint,
    gev_logpdf,
    gev_quantile,
)
from assay.certify.gev_likelihood import (
    _XI_BOUNDS,
    _gumbel_start,
    _minimize,
    _nll_vg,
    _padded,
    _standardize,
    _sum_ll,
)


def _nll_quantile_profile(phi: Array, qz: Array, gp: Array, zw: Array) -> Array:
    """NLL with the quantile at Gumbel variate ``gp`` fixed to ``qz``; phi = (log sigma, xi)."""
    sigma = jnp.exp(phi[0])
    mu = qz - sigma * _expm1_over(gp, phi[1])
    return -_sum_ll(gev_logpdf(zw[0], mu, sigma, phi[1]), zw)


def _nll_endpoint_profile(phi: Array, ez: Array, zw: Array) -> Array:
    """NLL with the end point fixed to ``ez`` (xi < 0); phi = (log sigma, xi).

    Written in ``t = 1 + xi (z - mu) / sigma = -xi (e - z) / sigma`` directly to avoid the
    cancellation in ``mu = e + sigma / xi``.
    """
    sigma = jnp.exp(phi[0])
    xi = phi[1]
    t = -xi * (ez - zw[0]) / sigma
    inside = t > 0.0
    log_t = jnp.log(jnp.where(inside, t, 1.0))
    ll = -jnp.log(sigma) - (1.0 + 1.0 / xi) * log_t - jnp.exp(-log_t / xi)
    return -_sum_ll(jnp.where(inside, ll, -jnp.inf), zw)


_qprof_vg = jax.jit(jax.value_and_grad(_nll_quantile_profile))
_eprof_vg = jax.jit(jax.value_and_grad(_nll_endpoint_profile))


@dataclass(frozen=True)
class _Profile:
    """Profile negative log-likelihood of one quantity on standardized data."""

    z: Array
    theta_hat: np.ndarray
    nll_min: float
    quantity: str
    gp: float  # Gumbel variate of the quantile's probability (quantile only)

    def value(self, v: float, warm: np.ndarray | None) -> tuple[float, np.ndarray]:
        """Profile nll at standardized value v, and the optimizing (log sigma, xi)."""
        ls_hat, xi_hat = self.theta_hat[1], self.theta_hat[2]
        args: tuple[Any, ...]
        if self.quantity == "quantile":
            starts = [np.array([ls_hat, xi_hat]), np.array([ls_hat, 0.0])]
            bounds = [(None, None), _XI_BOUNDS]
            vg, args = _qprof_vg, (jnp.asarray(v), jnp.asarray(self.gp), self.z)
        else:
            xi0 = min(xi_hat, -0.05)
            starts = [np.array([ls_hat, xi0]), np.array([ls_hat, -0.5])]
            bounds = [(None, None), (_XI_BOUNDS[0], -1e-6)]
            vg, args = _eprof_vg, (jnp.asarray(v), self.z)
        if warm is not None:
            starts.insert(0, warm)
        res = _minimize(vg, starts, bounds, *args, first=True)
        if res is None:
            return math.inf, starts[0]
        return float(res.fun), np.asarray(res.x)

    def limit(self, v_hat: float, crit: float, direction: int, scale: float, floor: float) -> float:
        """Where the profile rises ``crit`` above its minimum, walking from v_hat in direction.

        ``floor`` bounds the walk downwards (end point: the sample maximum); returns the bound
        itself when the profile never rises enough there, and +-inf upwards.
        """
        prev_v, warm = v_hat, None
        for k in range(60):
            if direction > 0:
                v = v_hat + scale * 0.05 * 2.0**k
            elif math.isfinite(floor):
                v = floor + (v_hat - floor) * 0.5 ** (k + 1)
            else:
                v = v_hat - scale * 0.05 * 2.0**k
            f, phi = self.value(v, warm)
            if f - self.nll_min >= crit:
                break
            prev_v, warm = v, phi
        else:
            if direction > 0:
                return math.inf
            return floor if math.isfinite(floor) else -math.inf
        w = warm

        def root(u: float) -> float:
            return self.value(u, w)[0] - self.nll_min - crit

        lo, hi = (prev_v, v) if prev_v < v else (v, prev_v)
        if root(lo) * root(hi) > 0:
            return v
        return float(scipy.optimize.brentq(root, lo, hi, xtol=1e-10, rtol=1e-10))


def _gumbel_nll(z: np.ndarray, theta_hat: np.ndarray) -> float:
    """Minimum nll with xi = 0 (the end-point profile's limit at infinity)."""
    zj = _padded(z)

    def vg(v: Array, zz: Array) -> Any:
        f, g = _nll_vg(jnp.concatenate([v, jnp.zeros(1)]), zz)
        return f, g[:2]

    res = _minimize(vg, [theta_hat[:2], _gumbel_start(z)[:2]], [(None, None)] * 2, zj)
    return math.inf if res is None else float(res.fun)


def _endpoint_lower_unbounded(prof: _Profile, crit: float, zmax: float, sig: float) -> float:
    """Lower profile limit of the end point when xi_hat >= 0 (estimate at infinity)."""
    prev, warm = zmax, None
    for k in range(50):
        v = zmax + sig * 0.05 * 2.0**k
        f, phi = prof.value(v, warm)
        if f - prof.nll_min < crit:

            def root(u: float, w: np.ndarray | None = warm) -> float:
                return prof.value(u, w)[0] - prof.nll_min - crit

            if k == 0 or root(prev) * root(v) > 0:
                return v if k > 0 else zmax
            return float(scipy.optimize.brentq(root, prev, v, xtol=1e-10, rtol=1e-10))
        prev, warm = v, phi
    return math.inf


class _Estimate(Protocol):
    """What a profile needs of a maximum-likelihood fit (`GEVFit` has it)."""

    @property
    def data(self) -> np.ndarray: ...
    @property
    def n(self) -> int: ...
    @property
    def mu(self) -> float: ...
    @property
    def sigma(self) -> float: ...
    @property
    def xi(self) -> float: ...
    @property
    def nll(self) -> float: ...


def _profile_of(
    fit: _Estimate, quantity: str, content: float
) -> tuple[_Profile, float, float, float]:
    """The profile of `quantity` (``"quantile"`` of probability `content`, or ``"endpoint"``)
    of a fit, the standardization (loc, scale) and the standardized estimate of the quantity."""
    loc, scale = _standardize(fit.data)
    theta = np.array(
        [(fit.mu - loc) / scale, math.log(fit.sigma / scale), fit.xi], dtype=np.float64
    )
    n_log_scale = fit.n * math.log(scale)
    gp = -math.log(-math.log(content)) if quantity == "quantile" else 0.0
    with jax.enable_x64(True):
        z = _padded((fit.data - loc) / scale)
        prof = _Profile(z, theta, fit.nll - n_log_scale, quantity, gp)
    if quantity == "quantile":
        v_hat = float(_gev_np(gev_quantile, content, theta[0], math.exp(theta[1]), theta[2]))
    else:
        v_hat = float(_gev_np(gev_endpoint, theta[0], math.exp(theta[1]), theta[2]))
    return prof, loc, scale, v_hat


def _profile_limit(
    fit: _Estimate, quantity: str, content: float, crit: float, direction: int
) -> float:
    """The lower (`direction` -1) or upper (+1) confidence limit of `quantity` in data units:
    where its profile rises `crit` above the minimum."""
    prof, loc, scale, v_hat = _profile_of(fit, quantity, content)
    sig = math.exp(prof.theta_hat[1])
    zmax = float((np.max(fit.data) - loc) / scale)
    with jax.enable_x64(True):
        if quantity == "quantile":
            v = prof.limit(v_hat, crit, direction, sig, -math.inf)
        elif math.isfinite(v_hat):
            if direction > 0:
                # As the end point -> inf the profile tends to the Gumbel fit's nll.
                gumbel = _gumbel_nll((fit.data - loc) / scale, prof.theta_hat)
                if gumbel - prof.nll_min < crit:
                    return math.inf
            v = prof.limit(v_hat, crit, direction, sig, zmax if direction < 0 else math.inf)
        else:
            if direction > 0:
                return math.inf
            # xi_hat >= 0: the profile decreases from the sample maximum towards inf.
            v = _endpoint_lower_unbounded(prof, crit, zmax, sig)
    return loc + scale * v
