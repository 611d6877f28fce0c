"""The generalized extreme value (GEV) distribution: density, fitting and tolerance bounds.

Sign convention is Coles' (2001): the shape ``xi < 0`` means a bounded upper tail with end point
``mu - sigma / xi``; ``xi = 0`` is the Gumbel distribution; ``xi > 0`` a heavy (Fréchet) tail.
``scipy.stats.genextreme`` uses ``c = -xi``.

The density functions are pure JAX and differentiable everywhere in the support, including
through ``xi = 0``: every expression is written in terms of the two functions
``log1p(xi z) / xi`` and ``expm1(xi g) / xi``, evaluated by a short Taylor series when their
argument is small, so there is no ``0 / 0`` at the Gumbel limit.

`fit_gev` fits by maximum likelihood (with Hessian standard errors and profile-likelihood
intervals) or by a Bayesian posterior (NumPyro NUTS). All fitting runs in float64 inside a
``jax.enable_x64(True)`` context, whatever the global setting, and leaves the global setting alone.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, field
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize
import scipy.stats
from jaxtyping import Array, ArrayLike, Float

from assay._types import Key

__all__ = [
    "GEVFit",
    "fit_gev",
    "gev_cdf",
    "gev_endpoint",
    "gev_logpdf",
    "gev_quantile",
    "gev_sample",
    "order_statistic_index",
]

logger = logging.getLogger(__name__)

_SERIES_CUTOFF = 1e-3
"""Below this |argument| the log1p/expm1 quotients use a 5-term series (error < 2e-16)."""

_XI_BOUNDS = (-1.0, 2.0)
"""Shape range searched by maximum likelihood: for xi < -1 the likelihood is unbounded."""

_PENALTY = 1e10
"""Objective value returned to SciPy for a parameter vector outside the data's support."""

Rule = Literal["coherent", "paper", "order"]


# --------------------------------------------------------------------------------------------
# Density, distribution function, quantile, sampling
# --------------------------------------------------------------------------------------------


def _log1p_over(z: Array, xi: Array) -> tuple[Array, Array]:
    """``log1p(xi z) / xi`` (-> z as xi -> 0) and whether ``1 + xi z > 0``."""
    u = xi * z
    inside = u > -1.0
    small = jnp.abs(u) < _SERIES_CUTOFF
    series = z * (1.0 - u / 2.0 + u**2 / 3.0 - u**3 / 4.0 + u**4 / 5.0)
    ok = inside & ~small
    u_safe = jnp.where(ok, u, 1.0)
    xi_safe = jnp.where(ok, xi, 1.0)
    y = jnp.where(small, series, jnp.log1p(u_safe) / xi_safe)
    return y, inside


def _expm1_over(g: Array, xi: Array) -> Array:
    """``expm1(xi g) / xi`` (-> g as xi -> 0) for finite g."""
    v = xi * g
    small = jnp.abs(v) < _SERIES_CUTOFF
    series = g * (1.0 + v / 2.0 + v**2 / 6.0 + v**3 / 24.0 + v**4 / 120.0)
    v_safe = jnp.where(small, 1.0, v)
    xi_safe = jnp.where(small, 1.0, xi)
    return jnp.where(small, series, jnp.expm1(v_safe) / xi_safe)


def _from_gumbel(g: Array, mu: Array, sigma: Array, xi: Array) -> Array:
    """Map a standard Gumbel variate (or ``-log(-log p)``, possibly +-inf) to the GEV scale."""
    finite = jnp.isfinite(g)
    g_safe = jnp.where(finite, g, 0.0)
    xi_nz = jnp.where(xi == 0.0, 1.0, xi)
    end = mu - sigma / xi_nz
    top = jnp.where(xi < 0.0, end, jnp.inf)
    bottom = jnp.where(xi > 0.0, end, -jnp.inf)
    inner = mu + sigma * _expm1_over(g_safe, xi)
    return jnp.where(finite, inner, jnp.where(g > 0.0, top, bottom))


def gev_logpdf(x: ArrayLike, mu: ArrayLike, sigma: ArrayLike, xi: ArrayLike) -> Float[Array, "..."]:
    """Log density of GEV(mu, sigma, xi) (Coles' sign convention).

    ``-inf`` outside the support and on its boundary (where the density is 0 for ``xi > -1``);
    never NaN for finite parameters with ``sigma > 0``.

    Args:
        x: points.
        mu: location.
        sigma: scale, positive.
        xi: shape; ``xi < 0`` has a bounded upper tail.

    Returns:
        The log density, broadcast over the arguments.

    Example:
        >>> float(gev_logpdf(0.0, 0.0, 1.0, 0.0))  # Gumbel: log(exp(-1))
        -1.0
    """
    x, mu, sigma, xi = (jnp.asarray(a, dtype=float) for a in (x, mu, sigma, xi))
    z = (x - mu) / sigma
    y, inside = _log1p_over(z, xi)
    y = jnp.where(inside, y, 0.0)
    inner = -jnp.log(sigma) - (1.0 + xi) * y - jnp.exp(-y)
    # On the boundary 1 + xi z = 0 with xi <= -1 the density is 1/sigma (xi = -1) or +inf.
    on_edge = (xi * z == -1.0) & (xi <= -1.0)
    edge = jnp.where(xi == -1.0, -jnp.log(sigma), jnp.inf)
    return jnp.where(inside, inner, jnp.where(on_edge, edge, -jnp.inf))


def gev_cdf(x: ArrayLike, mu: ArrayLike, sigma: ArrayLike, xi: ArrayLike) -> Float[Array, "..."]:
    """Distribution function ``exp(-(1 + xi z)^(-1/xi))``: 0 below and 1 above the support.

    Args:
        x: points.
        mu: location.
        sigma: scale, positive.
        xi: shape (Coles' convention).

    Returns:
        P(X <= x), broadcast over the arguments.

    Example:
        >>> round(float(gev_cdf(0.0, 0.0, 1.0, 0.0)), 6)  # exp(-1)
        0.367879
    """
    x, mu, sigma, xi = (jnp.asarray(a, dtype=float) for a in (x, mu, sigma, xi))
    z = (x - mu) / sigma
    y, inside = _log1p_over(z, xi)
    y = jnp.where(inside, y, 0.0)
    outside = jnp.where(xi < 0.0, 1.0, 0.0)
    return jnp.where(inside, jnp.exp(-jnp.exp(-y)), outside)


def gev_quantile(
    p: ArrayLike, mu: ArrayLike, sigma: ArrayLike, xi: ArrayLike
) -> Float[Array, "..."]:
    """Quantile function ``mu + sigma ((-log p)^(-xi) - 1) / xi``.

    ``p = 1`` gives the upper end point (``inf`` unless ``xi < 0``), ``p = 0`` the lower one;
    ``p`` outside [0, 1] gives NaN.

    Args:
        p: probabilities.
        mu: location.
        sigma: scale, positive.
        xi: shape (Coles' convention).

    Returns:
        The quantiles, broadcast over the arguments.

    Example:
        >>> float(gev_quantile(1.0, 0.0, 1.0, -0.5))  # end point mu - sigma / xi
        2.0
    """
    p, mu, sigma, xi = (jnp.asarray(a, dtype=float) for a in (p, mu, sigma, xi))
    g = -jnp.log(-jnp.log(p))
    return _from_gumbel(g, mu, sigma, xi)


def gev_sample(
    key: Key, mu: ArrayLike, sigma: ArrayLike, xi: ArrayLike, shape: tuple[int, ...]
) -> Float[Array, "..."]:
    """Draw GEV(mu, sigma, xi) variates by transforming standard Gumbel draws.

    Args:
        key: JAX random key.
        mu: location (broadcastable to ``shape``).
        sigma: scale, positive.
        xi: shape (Coles' convention).
        shape: output shape.

    Returns:
        An array of ``shape`` draws.

    Example:
        >>> x = gev_sample(jax.random.key(0), 0.0, 1.0, -0.5, (1000,))
        >>> bool(x.max() <= 2.0)
        True
    """
    mu, sigma, xi = (jnp.asarray(a, dtype=float) for a in (mu, sigma, xi))
    g = jax.random.gumbel(key, shape, dtype=mu.dtype)
    return _from_gumbel(g, mu, sigma, xi)


def gev_endpoint(mu: ArrayLike, sigma: ArrayLike, xi: ArrayLike) -> Float[Array, "..."]:
    """Upper end point of the support: ``mu - sigma / xi`` for ``xi < 0``, ``inf`` otherwise.

    Args:
        mu: location.
        sigma: scale, positive.
        xi: shape (Coles' convention).

    Returns:
        The end point, broadcast over the arguments.

    Example:
        >>> float(gev_endpoint(1.0, 2.0, -0.5))
        5.0
    """
    mu, sigma, xi = (jnp.asarray(a, dtype=float) for a in (mu, sigma, xi))
    xi_nz = jnp.where(xi < 0.0, xi, -1.0)
    return jnp.where(xi < 0.0, mu - sigma / xi_nz, jnp.inf)


def order_statistic_index(n: int, content: float, confidence: float) -> int | None:
    """Wilks' distribution-free upper tolerance bound: which order statistic to use.

    The k-th smallest of n i.i.d. values, X_(k), exceeds the ``content`` quantile with probability
    ``P(Binomial(n, content) <= k - 1)``. Returns the smallest such k reaching ``confidence``,
    or ``None`` when even the sample maximum is not enough (k > n).

    Args:
        n: sample size.
        content: fraction of the population to lie below the bound, in (0, 1].
        confidence: required probability, in (0, 1).

    Returns:
        The 1-based index k, or None.

    Example:
        >>> order_statistic_index(200, 0.97, 0.97)
        199
        >>> order_statistic_index(50, 0.97, 0.97) is None
        True
    """
    _check_content_confidence(content, confidence)
    ks = np.arange(1, n + 1)
    ok = scipy.stats.binom.cdf(ks - 1, n, content) >= confidence
    if not ok.any():
        return None
    return int(ks[np.argmax(ok)])


# --------------------------------------------------------------------------------------------
# Likelihood pieces (all on standardized data z = (x - loc) / scale)
# --------------------------------------------------------------------------------------------


def _padded(z: ArrayLike, size: int = 0, minimum: int = 16) -> Array:
    """Data as a (2, m) array of values and 0/1 weights, m the power of two at or above
    max(`minimum`, z.size, `size`).

    Padding to a few bucket sizes lets the jitted likelihoods compile once per bucket rather
    than once per sample size (`size` pads several samples to one bucket); padded entries
    repeat a data value and have weight 0.
    """
    z = np.asarray(z, dtype=np.float64)
    m = 1 << (max(minimum, z.size, size) - 1).bit_length()
    values = np.full(m, z[0])
    values[: z.size] = z
    weights = np.zeros(m)
    weights[: z.size] = 1.0
    return jnp.asarray(np.stack([values, weights]))


def _sum_ll(ll: Array, zw: Array) -> Array:
    return jnp.sum(jnp.where(zw[1] > 0.0, ll, 0.0))


def _nll(theta: Array, zw: Array) -> Array:
    """Negative log-likelihood in (mu, log sigma, xi) of padded data."""
    return -_sum_ll(gev_logpdf(zw[0], theta[0], jnp.exp(theta[1]), theta[2]), zw)


def _nll_natural(params: Array, zw: Array) -> Array:
    """Negative log-likelihood in (mu, sigma, xi) of padded data."""
    return -_sum_ll(gev_logpdf(zw[0], params[0], params[1], params[2]), zw)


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


_nll_vg = jax.jit(jax.value_and_grad(_nll))
_nll_hess = jax.jit(jax.hessian(_nll_natural))
_nll_jit = jax.jit(_nll)
_qprof_vg = jax.jit(jax.value_and_grad(_nll_quantile_profile))
_eprof_vg = jax.jit(jax.value_and_grad(_nll_endpoint_profile))


def _scipy_fun(vg: Any, *args: Any) -> Any:
    """Wrap a jitted value-and-grad for SciPy: float64 numpy out, a penalty where not finite.

    The wrapper remembers the best finite point it was called at (``fun.best``), for when the
    optimizer ends on an infeasible point (a flat direction leading out of the support).
    """
    best: list[Any] = [math.inf, None]

    def fun(v: np.ndarray) -> tuple[float, np.ndarray]:
        val, grad = vg(jnp.asarray(v), *args)
        val = float(val)
        grad = np.asarray(grad, dtype=np.float64)
        if not (math.isfinite(val) and np.all(np.isfinite(grad))):
            return _PENALTY, np.zeros_like(grad)
        if val < best[0]:
            best[0], best[1] = val, np.array(v, dtype=np.float64)
        return val, grad

    fun.best = best  # type: ignore[attr-defined]
    return fun


def _minimize(
    vg: Any, starts: list[np.ndarray], bounds: list[Any], *args: Any, first: bool = False
) -> Any:
    """L-BFGS-B from each feasible start; the best finite result (or None).

    With ``first``, stop at the first start that converges (warm-started profiles).
    """
    best = None
    for x0 in starts:
        fun = _scipy_fun(vg, *args)
        if fun(x0)[0] >= _PENALTY:
            continue
        res = scipy.optimize.minimize(
            fun,
            x0,
            jac=True,
            method="L-BFGS-B",
            bounds=bounds,
            options={"maxiter": 500, "ftol": 1e-15, "gtol": 1e-10},
        )
        if not (math.isfinite(res.fun) and res.fun < fun.best[0] + 1e-12):
            res = scipy.optimize.OptimizeResult(
                x=fun.best[1], fun=fun.best[0], success=False, message="best feasible point"
            )
        if best is None or res.fun < best.fun:
            best = res
        if first and res.success:
            break
    return best


def _lmoment_start(z: np.ndarray) -> np.ndarray:
    """Hosking's (1985) probability-weighted-moment estimates as (mu, log sigma, xi)."""
    x = np.sort(z)
    n = x.size
    i = np.arange(n)
    b0 = x.mean()
    b1 = np.sum(i / (n - 1) * x) / n
    b2 = np.sum(i * (i - 1) / ((n - 1) * (n - 2)) * x) / n
    l1, l2, l3 = b0, 2 * b1 - b0, 6 * b2 - 6 * b1 + b0
    t3 = l3 / l2
    c = 2.0 / (3.0 + t3) - math.log(2.0) / math.log(3.0)
    k = float(np.clip(7.8590 * c + 2.9554 * c**2, -0.9, 0.9))  # Hosking's k = -xi
    if abs(k) < 1e-6:
        sigma = l2 / math.log(2.0)
        mu = l1 - np.euler_gamma * sigma
    else:
        g = math.gamma(1.0 + k)
        sigma = l2 * k / ((1.0 - 2.0**-k) * g)
        mu = l1 - sigma * (1.0 - g) / k
    return np.array([mu, math.log(max(sigma, 1e-8)), -k])


def _gumbel_start(z: np.ndarray) -> np.ndarray:
    """Method-of-moments Gumbel start (always inside the support)."""
    sigma = math.sqrt(6.0) * float(np.std(z)) / math.pi
    return np.array([float(np.mean(z)) - np.euler_gamma * sigma, math.log(sigma), 0.0])


def _standardize(data: np.ndarray) -> tuple[float, float]:
    return float(np.mean(data)), float(np.std(data))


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


# --------------------------------------------------------------------------------------------
# Profile likelihood (MLE only)
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Fit result
# --------------------------------------------------------------------------------------------


def _check_content_confidence(content: float, confidence: float) -> None:
    if not (0.0 < content <= 1.0):
        raise ValueError(f"content must be in (0, 1], got {content!r}")
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")


def _upper_quantile(values: np.ndarray, q: float) -> float:
    """Linear-interpolation quantile that tolerates +inf values (inf when a neighbour is inf)."""
    v = np.sort(np.asarray(values, dtype=np.float64))
    pos = q * (v.size - 1)
    lo, hi = math.floor(pos), math.ceil(pos)
    if not math.isfinite(v[hi]):
        return math.inf
    return float(v[lo] + (pos - lo) * (v[hi] - v[lo]))


def _gev_np(fn: Any, *args: Any) -> np.ndarray:
    with jax.enable_x64(True):
        return np.asarray(_compiled(fn)(*(jnp.asarray(a, dtype=jnp.float64) for a in args)))


@functools.cache
def _compiled(fn: Any) -> Any:
    """`fn` compiled once per argument shape: op by op, one CDF curve for a figure compiled
    every elementwise operation and took 0.55 s."""
    return jax.jit(fn)


@dataclass(frozen=True, eq=False)
class GEVFit:
    """A fitted GEV distribution of block maxima.

    Attributes:
        method: ``"mle"`` or ``"bayes"``.
        mu: location (MLE estimate, or posterior median).
        sigma: scale.
        xi: shape, Coles' convention (``xi < 0``: bounded upper tail).
        se_mu: standard error of mu (MLE: inverse Hessian; Bayes: posterior sd).
        se_sigma: standard error of sigma.
        se_xi: standard error of xi.
        nll: negative log-likelihood of the data at (mu, sigma, xi).
        n: number of maxima fitted.
        data: the maxima.
        samples: posterior draws ``{"mu", "sigma", "xi"}`` (Bayes), else None.
        cov: 3x3 covariance of (mu, sigma, xi) (MLE: inverse Hessian; Bayes: posterior).
        diagnostics: JSON-serialisable figures about the fit (optimizer or sampler).
        warnings: plain-language concerns about the fit; empty when none.

    Example:
        >>> x = np.asarray(gev_sample(jax.random.key(1), 0.0, 1.0, -0.2, (200,)))
        >>> fit = fit_gev(x)
        >>> bool(fit.bound(0.97, 0.97) > fit.quantile(0.97))
        True
    """

    method: str
    mu: float
    sigma: float
    xi: float
    se_mu: float
    se_sigma: float
    se_xi: float
    nll: float
    n: int
    data: np.ndarray
    samples: dict[str, np.ndarray] | None = None
    cov: np.ndarray | None = None
    diagnostics: dict[str, Any] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    # ---- point-estimate distribution ----
    def cdf(self, x: ArrayLike) -> np.ndarray:
        """CDF at the point estimate."""
        return _gev_np(gev_cdf, x, self.mu, self.sigma, self.xi)

    def logpdf(self, x: ArrayLike) -> np.ndarray:
        """Log density at the point estimate."""
        return _gev_np(gev_logpdf, x, self.mu, self.sigma, self.xi)

    def quantile(self, p: ArrayLike) -> np.ndarray:
        """Quantile function at the point estimate."""
        return _gev_np(gev_quantile, p, self.mu, self.sigma, self.xi)

    # ---- uncertainty ----
    def prob_bounded(self) -> float:
        """P(xi < 0).

        Bayes: the fraction of posterior draws with xi < 0. MLE: the normal approximation
        ``Phi(-xi_hat / se_xi)`` (a one-sided Wald p-value turned around).
        """
        if self.samples is not None:
            return float(np.mean(self.samples["xi"] < 0.0))
        if not (math.isfinite(self.se_xi) and self.se_xi > 0):
            return float(self.xi < 0.0)
        return float(scipy.stats.norm.cdf(-self.xi / self.se_xi))

    def level_params(self, level: float) -> tuple[float, float, float]:
        """The paper's "level" GEVD parameters (mu*, sigma*, xi*).

        Bayes: the ``level`` quantile of each parameter's marginal posterior. MLE: estimate
        plus ``z_level`` standard errors for each (sigma floored at a tiny positive value).
        """
        if not (0.0 < level < 1.0):
            raise ValueError(f"level must be in (0, 1), got {level!r}")
        if self.samples is not None:
            s = self.samples
            return tuple(float(np.quantile(s[k], level)) for k in ("mu", "sigma", "xi"))  # type: ignore[return-value]
        zq = float(scipy.stats.norm.ppf(level))
        sigma = max(self.sigma + zq * self.se_sigma, 1e-12 * self.sigma)
        return (self.mu + zq * self.se_mu, sigma, self.xi + zq * self.se_xi)

    def _profile(self, quantity: str, content: float) -> tuple[_Profile, float, float, float]:
        """Profile object, standardization (loc, scale) and the standardized estimate."""
        loc, scale = _standardize(self.data)
        theta = np.array(
            [(self.mu - loc) / scale, math.log(self.sigma / scale), self.xi], dtype=np.float64
        )
        n_log_scale = self.n * math.log(scale)
        gp = -math.log(-math.log(content)) if quantity == "quantile" else 0.0
        with jax.enable_x64(True):
            z = _padded((self.data - loc) / scale)
            prof = _Profile(z, theta, self.nll - n_log_scale, quantity, gp)
        if quantity == "quantile":
            v_hat = float(_gev_np(gev_quantile, content, theta[0], math.exp(theta[1]), theta[2]))
        else:
            v_hat = float(_gev_np(gev_endpoint, theta[0], math.exp(theta[1]), theta[2]))
        return prof, loc, scale, v_hat

    def _profile_limit(self, quantity: str, content: float, crit: float, direction: int) -> float:
        prof, loc, scale, v_hat = self._profile(quantity, content)
        sig = math.exp(prof.theta_hat[1])
        zmax = float((np.max(self.data) - loc) / scale)
        with jax.enable_x64(True):
            if quantity == "quantile":
                v = prof.limit(v_hat, crit, direction, sig, -math.inf)
            elif math.isfinite(v_hat):
                if direction > 0:
                    # As the end point -> inf the profile tends to the Gumbel fit's nll.
                    gumbel = _gumbel_nll((self.data - loc) / scale, prof.theta_hat)
                    if gumbel - prof.nll_min < crit:
                        return math.inf
                v = prof.limit(v_hat, crit, direction, sig, zmax if direction < 0 else math.inf)
            else:
                if direction > 0:
                    return math.inf
                # xi_hat >= 0: the profile decreases from the sample maximum towards inf.
                v = _endpoint_lower_unbounded(prof, crit, zmax, sig)
        return loc + scale * v

    def profile_interval(
        self,
        quantity: Literal["quantile", "endpoint"] = "quantile",
        content: float = 0.97,
        level: float = 0.95,
    ) -> tuple[float, float]:
        """Two-sided profile-likelihood interval (Coles 2001, sec. 2.6.6) for a quantity.

        Args:
            quantity: ``"quantile"`` (the ``content`` quantile of the block maximum) or
                ``"endpoint"`` (the upper end point mu - sigma/xi, inf when xi >= 0).
            content: probability of the quantile (ignored for the end point).
            level: coverage of the interval, in (0, 1).

        Returns:
            (lower, upper); the upper limit may be inf.

        Raises:
            ValueError: for a Bayesian fit, an unknown quantity or a level outside (0, 1).
        """
        if self.method != "mle":
            raise ValueError(
                f"profile_interval needs a maximum-likelihood fit, got method={self.method!r}; "
                "use fit_gev(data, method='mle')"
            )
        if quantity not in ("quantile", "endpoint"):
            raise ValueError(f"quantity must be 'quantile' or 'endpoint', got {quantity!r}")
        if not (0.0 < level < 1.0):
            raise ValueError(f"level must be in (0, 1), got {level!r}")
        if quantity == "quantile" and not (0.0 < content < 1.0):
            raise ValueError(f"content must be in (0, 1) for a quantile, got {content!r}")
        crit = float(scipy.stats.chi2.ppf(level, 1)) / 2.0
        return (
            self._profile_limit(quantity, content, crit, -1),
            self._profile_limit(quantity, content, crit, +1),
        )

    # ---- bounds ----
    def bound(
        self, content: float = 0.97, confidence: float = 0.97, rule: Rule = "coherent"
    ) -> float | None:
        """Upper tolerance bound B: with ``confidence``, a fraction ``content`` of maxima <= B.

        Rules:
            ``"coherent"``: Bayes, the ``confidence`` quantile over posterior draws of each draw's
            ``content`` quantile; MLE, the profile-likelihood one-sided upper confidence limit of
            the ``content`` quantile (chi^2_1 quantile at ``2 confidence - 1``). ``content = 1``
            bounds the end point (inf when not bounded at that confidence).
            ``"paper"``: the end point of the ``level_params(confidence)`` GEVD when its xi < 0,
            else its ``content`` quantile (the paper authors' construction).
            ``"order"``: Wilks' distribution-free order statistic; None when there are too few
            maxima.

        Args:
            content: fraction of blocks whose maximum the bound must cover, in (0, 1].
            confidence: confidence level, in (0, 1).
            rule: one of the above.

        Returns:
            The bound (possibly inf), or None for the order rule with too few maxima.

        Raises:
            ValueError: unknown rule or content/confidence out of range.
        """
        _check_content_confidence(content, confidence)
        if rule == "order":
            k = order_statistic_index(self.n, content, confidence)
            return None if k is None else float(np.sort(self.data)[k - 1])
        if rule == "paper":
            mu, sigma, xi = self.level_params(confidence)
            if xi < 0.0:
                return float(_gev_np(gev_endpoint, mu, sigma, xi))
            return float(_gev_np(gev_quantile, content, mu, sigma, xi))
        if rule != "coherent":
            raise ValueError(f"rule must be 'coherent', 'paper' or 'order', got {rule!r}")
        if self.samples is not None:
            s = self.samples
            if content == 1.0:
                per_draw = _gev_np(gev_endpoint, s["mu"], s["sigma"], s["xi"])
            else:
                per_draw = _gev_np(gev_quantile, content, s["mu"], s["sigma"], s["xi"])
            return _upper_quantile(per_draw, confidence)
        crit = float(scipy.stats.chi2.ppf(2.0 * confidence - 1.0, 1)) / 2.0
        quantity = "endpoint" if content == 1.0 else "quantile"
        return self._profile_limit(quantity, content, crit, +1)

    def endpoint_bound(self, confidence: float = 0.97) -> float:
        """Upper confidence bound on the end point; inf when not credibly bounded."""
        b = self.bound(1.0, confidence, "coherent")
        assert b is not None
        return b

    # ---- serialisation ----
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``json.dumps`` works; inf/NaN use Python's JSON extensions)."""
        return {
            "method": self.method,
            "mu": self.mu,
            "sigma": self.sigma,
            "xi": self.xi,
            "se_mu": self.se_mu,
            "se_sigma": self.se_sigma,
            "se_xi": self.se_xi,
            "nll": self.nll,
            "n": self.n,
            "data": self.data.tolist(),
            "samples": None
            if self.samples is None
            else {k: v.tolist() for k, v in self.samples.items()},
            "cov": None if self.cov is None else self.cov.tolist(),
            "diagnostics": dict(self.diagnostics),
            "warnings": list(self.warnings),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GEVFit:
        """Inverse of `to_dict`."""
        samples = d.get("samples")
        cov = d.get("cov")
        return cls(
            method=str(d["method"]),
            mu=float(d["mu"]),
            sigma=float(d["sigma"]),
            xi=float(d["xi"]),
            se_mu=float(d["se_mu"]),
            se_sigma=float(d["se_sigma"]),
            se_xi=float(d["se_xi"]),
            nll=float(d["nll"]),
            n=int(d["n"]),
            data=np.asarray(d["data"], dtype=np.float64),
            samples=None
            if samples is None
            else {k: np.asarray(v, dtype=np.float64) for k, v in samples.items()},
            cov=None if cov is None else np.asarray(cov, dtype=np.float64),
            diagnostics=dict(d.get("diagnostics", {})),
            warnings=tuple(d.get("warnings", ())),
        )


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


# --------------------------------------------------------------------------------------------
# Fitting
# --------------------------------------------------------------------------------------------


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


def _fit_mle(x: np.ndarray) -> GEVFit:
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
        method="mle",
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


def _gev_model(z: Array) -> None:
    """NumPyro model on standardized maxima (mean 0, sd 1)."""
    import numpyro
    import numpyro.distributions as dist

    mu = numpyro.sample("mu", dist.Normal(0.0, 10.0))
    log_sigma = numpyro.sample("log_sigma", dist.Normal(0.0, 2.0))
    xi = numpyro.sample("xi", dist.Normal(0.0, 0.5))
    numpyro.factor("loglik", jnp.sum(gev_logpdf(z, mu, jnp.exp(log_sigma), xi)))


def _chain_method(chains: int) -> str:
    """Parallel when there is a device per chain, else vectorized.

    Measured on the 2-core CPU test machine (4 chains, 1000 + 2000 draws, Port Pirie):
    vectorized took 8-12 s and sequential 14-19 s, both dominated by XLA compilation, which
    sequential repeats for every chain.
    """
    return "parallel" if len(jax.devices()) >= chains else "vectorized"


_TARGET_ACCEPT = 0.95
"""NUTS target acceptance: smaller steps keep trajectories off the support's edge (at the
default 0.8, 1-2% of Port Pirie transitions diverged there; at 0.95 about 0.3%)."""


def _fit_bayes(x: np.ndarray, key: Key, chains: int, warmup: int, draws: int) -> GEVFit:
    from numpyro.diagnostics import effective_sample_size, split_gelman_rubin
    from numpyro.infer import MCMC, NUTS

    loc, scale = _standardize(x)
    z = (x - loc) / scale
    with jax.enable_x64(True):
        theta, _, _ = _mle_standardized(z)
        zj = jnp.asarray(z)
        k_init, k_run = jax.random.split(key)
        jitter = 0.05 * np.asarray(jax.random.normal(k_init, (chains, 3), dtype=jnp.float64))
        inits = theta[None, :] + jitter
        zw = _padded(z)
        feasible = np.array([math.isfinite(float(_nll_jit(jnp.asarray(t), zw))) for t in inits])
        inits[~feasible] = theta
        init_params = {
            "mu": jnp.asarray(inits[:, 0]),
            "log_sigma": jnp.asarray(inits[:, 1]),
            "xi": jnp.asarray(inits[:, 2]),
        }
        mcmc = MCMC(
            NUTS(_gev_model, target_accept_prob=_TARGET_ACCEPT),
            num_warmup=warmup,
            num_samples=draws,
            num_chains=chains,
            chain_method=_chain_method(chains),
            progress_bar=False,
        )
        mcmc.run(k_run, zj, init_params=init_params, extra_fields=("diverging",))
        by_chain = {k: np.asarray(v) for k, v in mcmc.get_samples(group_by_chain=True).items()}
        diverging = np.asarray(mcmc.get_extra_fields()["diverging"])
    post = {
        "mu": loc + scale * by_chain["mu"],
        "sigma": scale * np.exp(by_chain["log_sigma"]),
        "xi": by_chain["xi"],
    }
    rhat = {k: float(split_gelman_rubin(v)) for k, v in post.items()}
    ess = {k: float(effective_sample_size(v)) for k, v in post.items()}
    n_div = int(diverging.sum())
    total = int(diverging.size)
    flat = {k: v.reshape(-1) for k, v in post.items()}
    max_rhat = max(rhat.values())
    min_ess = min(ess.values())
    warnings: list[str] = []
    if not (max_rhat <= 1.01):
        warnings.append(
            f"The chains disagree (largest R-hat {max_rhat:.3f} > 1.01): the posterior is not "
            "reliably explored; increase warmup and draws."
        )
    if n_div > 0.01 * total:
        warnings.append(
            f"{n_div} of {total} draws ({100 * n_div / total:.1f}%) were divergent transitions "
            "(more than 1%): the sampler could not follow the posterior; results may be biased."
        )
    if not (min_ess >= 100 * chains):
        warnings.append(
            f"Only {min_ess:.0f} effective draws for some parameter (want at least "
            f"{100 * chains}); tail quantiles of the posterior are imprecise."
        )
    mu, sigma, xi = (float(np.median(flat[k])) for k in ("mu", "sigma", "xi"))
    with jax.enable_x64(True):
        nll = float(_nll_natural(jnp.asarray([mu, sigma, xi]), _padded(x)))
    cov = np.cov(np.stack([flat["mu"], flat["sigma"], flat["xi"]]))
    diagnostics: dict[str, Any] = {
        "chains": chains,
        "warmup": warmup,
        "draws": draws,
        "chain_method": _chain_method(chains),
        "r_hat": rhat,
        "r_hat_max": max_rhat,
        "ess": ess,
        "ess_min": min_ess,
        "divergences": n_div,
        "divergence_fraction": n_div / total,
        "prior": "standardized data: mu~N(0,10), log sigma~N(0,2), xi~N(0,0.5)",
    }
    return GEVFit(
        method="bayes",
        mu=mu,
        sigma=sigma,
        xi=xi,
        se_mu=float(np.std(flat["mu"], ddof=1)),
        se_sigma=float(np.std(flat["sigma"], ddof=1)),
        se_xi=float(np.std(flat["xi"], ddof=1)),
        nll=nll,
        n=int(x.size),
        data=x,
        samples=flat,
        cov=cov,
        diagnostics=diagnostics,
        warnings=tuple(warnings),
    )


def fit_gev(
    data: ArrayLike,
    method: Literal["mle", "bayes"] = "mle",
    *,
    key: Key | None = None,
    chains: int = 4,
    warmup: int = 1000,
    draws: int = 2000,
) -> GEVFit:
    """Fit a GEV distribution to block maxima.

    ``"mle"``: maximum likelihood by L-BFGS-B on (mu, log sigma, xi) of the standardized data,
    started from Hosking's probability-weighted-moment estimates with Gumbel fall-back starts,
    shape searched in [-1, 2]; standard errors from the inverse Hessian in (mu, sigma, xi).

    ``"bayes"``: NumPyro NUTS on the standardized data ``z = (x - mean) / sd`` with weakly
    informative priors mu_z ~ N(0, 10), log sigma_z ~ N(0, 2), xi ~ N(0, 0.5) (in data units:
    mu ~ N(mean, 10 sd), log sigma ~ N(log sd, 2)); chains start near the MLE. Point estimates are
    posterior medians; warnings are raised for R-hat > 1.01, more than 1% divergent transitions
    or fewer than 100 effective draws per chain.

    Args:
        data: 1-D block maxima, at least 10 finite values, not all equal.
        method: ``"mle"`` or ``"bayes"``.
        key: JAX random key; required for ``"bayes"``.
        chains: NUTS chains (Bayes).
        warmup: NUTS warm-up iterations per chain (Bayes).
        draws: NUTS draws kept per chain (Bayes).

    Returns:
        A `GEVFit`.

    Raises:
        ValueError: bad data, unknown method, or ``"bayes"`` without a key.

    Example:
        >>> x = np.asarray(gev_sample(jax.random.key(0), 3.0, 0.5, 0.1, (500,)))
        >>> fit = fit_gev(x)
        >>> abs(fit.mu - 3.0) < 4 * fit.se_mu
        True
    """
    if method not in ("mle", "bayes"):
        raise ValueError(f"method must be 'mle' or 'bayes', got {method!r}")
    x = _validate(data)
    if method == "mle":
        return _fit_mle(x)
    if key is None:
        raise ValueError("method='bayes' needs a random key, e.g. key=jax.random.key(0)")
    for name, val, lo in (("chains", chains, 1), ("warmup", warmup, 1), ("draws", draws, 2)):
        if not isinstance(val, int) or val < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {val!r}")
    return _fit_bayes(x, key, chains, warmup, draws)
