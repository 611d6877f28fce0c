"""Peaks over threshold: a generalized Pareto (GPD) tail fitted to the largest runs of each block.

The block-maximum certificate (`assay.certify.gev`) keeps one run per block. When the sampler
also keeps each block's ``k`` largest runs (``top``, shape ``(blocks, k)``, rows in descending
order), every run above ``u_min = max_b top[b, -1]`` is observed exactly (when ``k`` equals the
block size, every run is), and a threshold model can use all of them. For a threshold
``u >= u_min`` and a run X::

    P(X > x) = zeta * S(x - u),   S(y) = (1 + xi y / sigma)^(-1/xi),   x > u,

with the exceedance rate ``zeta = P(X > u)`` and the GPD survival S (Coles 2001, ch. 4; Coles'
sign convention, which is also ``scipy.stats.genpareto``'s: ``xi < 0`` is a bounded tail with end
point ``u - sigma / xi``, ``xi = 0`` the exponential limit). The ``content`` quantile x_c of the
maximum of ``block_size`` runs solves ``block_size * log(1 - zeta S(x_c - u)) = log(content)``,
so with ``p_c = 1 - content^(1 / block_size)``::

    x_c = u + sigma ((zeta / p_c)^xi - 1) / xi,

written with ``expm1(xi g) / xi`` (``g = log(zeta / p_c)``), which has no ``0 / 0`` at xi = 0.

`fit_pot` fits (zeta, sigma, xi) by maximum likelihood: the count of exceedances is
Binomial(N, zeta), N = blocks * block_size, and the excesses are GPD; the two factors separate,
so zeta_hat = N_u / N and (sigma, xi) come from the excesses alone. `POTFit.bound` is the
profile-likelihood upper confidence limit of x_c over the joint likelihood (Coles 2001,
sec. 4.3.3 reparametrizes the GPD by its return level the same way; here zeta is profiled too).

Sampling for tests and studies: `top_order_statistics` draws the exact top ``k`` of each block
of iid runs from a parent's upper-tail quantile function, by the Rényi representation of
uniform order statistics.

All numerics run in float64 inside ``jax.enable_x64(True)``; the likelihoods are compiled once
per padded size bucket (powers of two) and optimized by SciPy's L-BFGS-B, as in `gev`.

This module holds the entry functions; the GPD and its fit are in `assay.certify.pot_gpd`, the
threshold's candidates and stability table in `assay.certify.pot_stability`, and the results
with the profile bound in `assay.certify.pot_fit`.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from assay._types import Key
from assay.certify.pot_fit import POTBound, POTFit
from assay.certify.pot_gpd import _GPD, _fit_gpd, gpd_logpdf, gpd_survival
from assay.certify.pot_stability import (
    _MIN_EXCEEDANCES,
    _RULE,
    StabilityTable,
    _candidates,
    _choose,
    _stability,
)

__all__ = [
    "POTBound",
    "POTFit",
    "StabilityTable",
    "fit_pot",
    "gpd_logpdf",
    "gpd_survival",
    "top_order_statistics",
]

logger = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------
# Fitting
# --------------------------------------------------------------------------------------------


def _validate_top(top: Any, block_size: Any) -> np.ndarray:
    arr = np.asarray(top)
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(
            "top must be a 2-D array (blocks, k) of each block's k largest runs, got an array "
            f"of shape {arr.shape}"
        )
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"top must be numeric, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if isinstance(block_size, bool) or not isinstance(block_size, int | np.integer):
        raise ValueError(f"block_size must be an integer, got {block_size!r}")
    if block_size < arr.shape[1]:
        raise ValueError(
            f"block_size = {block_size} is smaller than the {arr.shape[1]} runs kept per block "
            "(top's second axis); give the number of runs each block simulated"
        )
    bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
    if bad.size:
        shown = ", ".join(str(b) for b in bad[:10]) + (", ..." if bad.size > 10 else "")
        raise ValueError(
            f"top must be finite; {bad.size} blocks hold NaN or inf values (blocks {shown}): "
            "failed simulations or a metric that is not finite; fix or drop those blocks"
        )
    unsorted = np.flatnonzero(np.any(np.diff(arr, axis=1) > 0.0, axis=1))
    if unsorted.size:
        shown = ", ".join(str(b) for b in unsorted[:10]) + (", ..." if unsorted.size > 10 else "")
        raise ValueError(
            f"each row of top must be in descending order (largest run first); {unsorted.size} "
            f"blocks are not (blocks {shown})"
        )
    return arr


def fit_pot(
    top: ArrayLike,
    *,
    block_size: int,
    threshold: float | None = None,
    confidence: float = 0.97,
) -> POTFit:
    """Fit a peaks-over-threshold model (binomial rate, GPD excesses) to blocks' largest runs.

    The exceedances of the threshold u are the kept runs strictly above u; every run above
    ``u_min = max_b top[b, -1]`` was kept, so any ``u >= u_min`` sees all of its exceedances
    (every threshold does when ``k == block_size``). zeta_hat = N_u / N exactly; (sigma, xi) by
    maximum likelihood (L-BFGS-B on (log sigma, xi) of the excesses scaled by their mean, shape
    searched in [-1, 2], several starts), with standard errors from the inverse observed
    information.

    With ``threshold=None`` the threshold is chosen from up to 20 candidates: order statistics
    of the pooled kept runs with N_u geometrically spaced from about 50 exceedances down to the
    lowest threshold allowed (``u_min``, and no lower than leaving ``N^(2/3)`` runs above it,
    the order of the error-optimal count for tails with second-order parameter -1; Hall &
    Welsh 1985). Each candidate is fitted, and the lowest whose shape estimate lies inside the
    Wald interval of the shape at every higher regular candidate is chosen, with the intervals
    at the family-wise level ``confidence`` (Bonferroni over the m - 1 comparisons): a formal
    reading of the parameter-stability plot (Coles 2001, sec. 4.3.1), in which the estimates
    above a valid threshold agree up to sampling variability. The table of all candidates
    (u, N_u, xi, sigma* = sigma - xi u, and their intervals at ``confidence``) is kept in the
    result, with the rule in words.

    Args:
        top: ``(blocks, k)`` array of each block's k largest runs, rows in descending order
            (values may repeat), all finite.
        block_size: runs simulated per block (>= k).
        threshold: the threshold u, at least ``u_min``; None chooses it (see above).
        confidence: level of the stability table's intervals and family-wise level of the
            selection rule, in (0, 1).

    Returns:
        A `POTFit`.

    Raises:
        ValueError: a malformed ``top`` (naming the blocks with non-finite values or out of
            order), a threshold below ``u_min``, fewer than 30 exceedances, or constant excesses.

    Example:
        >>> top = top_order_statistics(jax.random.key(0), blocks=200, block_size=1000, k=16,
        ...                            tail_quantile=lambda s: 1.0 - s ** (1 / 3))
        >>> fit = fit_pot(top, block_size=1000)
        >>> bool(fit.xi < 0 and fit.endpoint > top.max())
        True
    """
    arr = _validate_top(top, block_size)
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    blocks, kept = arr.shape
    n_total = blocks * int(block_size)
    u_min = float(np.max(arr[:, -1])) if block_size > kept else -math.inf
    pooled = np.sort(arr.ravel())[::-1]
    if threshold is not None:
        threshold = float(threshold)
        if not math.isfinite(threshold):
            raise ValueError(f"threshold must be finite, got {threshold!r}")
        if threshold < u_min:
            raise ValueError(
                f"threshold = {threshold!r} is below u_min = {u_min!r}, the largest of the "
                f"blocks' {kept}-th largest runs: below it some exceedances were not kept. Give "
                "a threshold >= u_min, or keep more runs per block"
            )
        n_u = int(np.sum(pooled > threshold))
        if n_u < _MIN_EXCEEDANCES:
            raise ValueError(
                f"threshold = {threshold!r} has {n_u} exceedances; at least {_MIN_EXCEEDANCES} "
                f"are needed: lower the threshold (>= u_min = {u_min!r}) or simulate more blocks"
            )
    cands = _candidates(pooled, u_min, n_total)
    if threshold is None and not cands:
        usable = int(np.sum(pooled > u_min))
        raise ValueError(
            f"too few exceedances: {usable} runs lie above u_min = {u_min!r} and at least "
            f"{_MIN_EXCEEDANCES + 1} are needed to choose a threshold; simulate more blocks or "
            "keep more runs per block"
        )
    with jax.enable_x64(True):
        table, fits = _stability(pooled, cands, confidence)
        warnings: list[str] = []
        gpd: _GPD | None = None
        if threshold is None:
            chosen, rule_warnings, z = _choose(table, fits)
            warnings.extend(rule_warnings)
            u, n_u = cands[chosen]
            gpd = fits[chosen]
            table = dataclasses.replace(table, chosen=chosen, rule=_RULE.format(z=z))
            choice = "automatic"
        else:
            u, choice = threshold, "given"
        excess = pooled[:n_u] - u
        if np.ptp(excess) == 0.0:
            raise ValueError(
                f"the {n_u} excesses over u = {u!r} are all equal ({excess[0]!r}): the metric "
                "has an atom there and no continuous tail; a GPD cannot be fitted"
            )
        if gpd is None:
            gpd = _fit_gpd(excess, size=int(np.max(table.exceedances, initial=0)))
    zeta = n_u / n_total
    warnings = [*gpd.warnings, *warnings]
    if not gpd.converged:
        logger.info("L-BFGS-B did not report convergence; best point of all starts kept")
    binomial_ll = n_u * math.log(zeta)
    if n_u < n_total:
        binomial_ll += (n_total - n_u) * math.log1p(-zeta)
    return POTFit(
        threshold=float(u),
        threshold_choice=choice,
        u_min=u_min,
        exceedances=int(n_u),
        n=n_total,
        blocks=blocks,
        block_size=int(block_size),
        kept=kept,
        zeta=zeta,
        se_zeta=math.sqrt(zeta * (1.0 - zeta) / n_total),
        sigma=gpd.sigma,
        se_sigma=math.sqrt(gpd.cov[0, 0]) if gpd.regular else math.nan,
        xi=gpd.xi,
        se_xi=math.sqrt(gpd.cov[1, 1]) if gpd.regular else math.nan,
        cov=gpd.cov,
        nll=gpd.nll - binomial_ll,
        regular=gpd.regular,
        warnings=tuple(warnings),
        stability=table,
        excesses=excess,
        diagnostics={"converged": gpd.converged, "max_abs_grad_standardized": gpd.max_abs_grad},
    )


# --------------------------------------------------------------------------------------------
# Exact top order statistics
# --------------------------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("blocks", "k"))
def _top_log_cdf(key: Key, n: Array, *, blocks: int, k: int) -> Array:
    """``log U_(n), log U_(n-1), ...`` (the k largest of n uniforms) for each block."""

    def one(b: Array) -> Array:
        e = jax.random.exponential(jax.random.fold_in(key, b), (k,), dtype=jnp.float64)
        return -jnp.cumsum(e / (n - jnp.arange(k, dtype=jnp.float64)))

    return jax.vmap(one)(jnp.arange(blocks))


def top_order_statistics(
    key: Key,
    *,
    blocks: int,
    block_size: int,
    k: int,
    tail_quantile: Callable[[np.ndarray], ArrayLike],
) -> Float[np.ndarray, "blocks k"]:
    """Exact draws of the k largest of ``block_size`` iid runs in each of ``blocks`` blocks.

    The top of n uniforms is ``U_(n) = V_1^(1/n)``, ``U_(n-1) = U_(n) V_2^(1/(n-1))``, ... with
    iid uniform V (Rényi's representation), so ``log U_(n-j) = -sum_{i<=j} E_i / (n - i)`` with
    standard exponentials E; the runs are ``tail_quantile(1 - U)``, with ``1 - U`` computed as
    ``-expm1(log U)`` so that the survival probabilities stay exact for large blocks. Block b
    draws from ``fold_in(key, b)``, so a block's runs do not depend on how many blocks are drawn.

    Args:
        key: JAX random key.
        blocks: number of blocks.
        block_size: runs per block, n.
        k: runs kept per block, 1 <= k <= n.
        tail_quantile: ``s -> F^{-1}(1 - s)``, the parent's upper-tail quantile, vectorized over
            a NumPy float64 array of survival probabilities s in (0, 1] (NumPy, SciPy or JAX
            functions all work).

    Returns:
        A float64 ``(blocks, k)`` array, each row in descending order.

    Raises:
        ValueError: bad sizes, or a ``tail_quantile`` that returns the wrong shape.

    Example:
        >>> top = top_order_statistics(jax.random.key(0), blocks=3, block_size=1000, k=4,
        ...                            tail_quantile=lambda s: -np.log(s))
        >>> top.shape, bool(np.all(np.diff(top, axis=1) <= 0))
        ((3, 4), True)
    """
    for name, val in (("blocks", blocks), ("block_size", block_size), ("k", k)):
        if isinstance(val, bool) or not isinstance(val, int | np.integer) or val < 1:
            raise ValueError(f"{name} must be a positive integer, got {val!r}")
    if k > block_size:
        raise ValueError(f"k = {k} exceeds block_size = {block_size}: a block has only n runs")
    with jax.enable_x64(True):
        log_cdf = _top_log_cdf(key, jnp.asarray(float(block_size)), blocks=int(blocks), k=int(k))
        survival = np.asarray(-jnp.expm1(log_cdf), dtype=np.float64)
    values = np.asarray(tail_quantile(survival), dtype=np.float64)
    if values.shape != survival.shape:
        raise ValueError(
            f"tail_quantile returned shape {values.shape} for survival probabilities of shape "
            f"{survival.shape}; it must be vectorized elementwise"
        )
    return values
