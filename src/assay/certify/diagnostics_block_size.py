"""Block-size stability of a GEV fit: does it predict the fit at twice the block size?

Under the GEV the maximum of two consecutive blocks is again GEV, with parameters the
block-size-n fit predicts. `block_size_stability` merges pairs of blocks and compares the
predicted shape and quantile with a fit of the merged maxima, by Wald tests whose standard
errors come from the two fits' joint sandwich covariance (`Stability`); a disagreement says
that the blocks may be too small for the GEV.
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
from jaxtyping import Array, ArrayLike

from assay.certify.gev import fit_gev
from assay.certify.gev_distribution import _expm1_over, gev_logpdf, gev_quantile
from assay.certify.gev_likelihood import _nll_hess, _padded
from assay.certify.records import Record

__all__ = ["Stability", "StabilityRow", "block_size_stability"]


@dataclass(frozen=True)
class StabilityRow(Record):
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


@dataclass(frozen=True)
class Stability(Record):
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
        >>> from assay.certify.gev_distribution import gev_sample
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
