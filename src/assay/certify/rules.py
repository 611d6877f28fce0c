"""Bound rules: every way assay turns block maxima into an upper tolerance bound, in one registry.

A bound B of block maxima at (content, confidence) claims: with probability `confidence` over the
simulations, at least a fraction `content` of blocks have their maximum at or below B. The rules:

- ``"guarded"`` (stated in certificates): the calibrated GEV bound when the GEV fit is regular,
  never below the order-statistic bound where one exists; the order-statistic bound alone when
  the fit is irregular; no bound when neither is available. Each certificate says which case
  applied and why (`StatedBound.reason`).
- ``"calibrated"``: the one-sided profile-likelihood upper limit of the GEV's `content` quantile,
  with its critical value calibrated by a parametric bootstrap so that it covers at `confidence`
  whatever the shape in a confidence interval of the fitted one (`calibrated_crit`), instead of
  the chi-square value that holds only as the number of blocks grows.
- ``"coherent"``: the same limit at the chi-square critical value (`GEVFit.bound`).
- ``"paper"``: the paper authors' construction (`GEVFit.bound`).
- ``"order"``: Wilks' distribution-free order statistic, exact for any continuous parent and
  conservative with atoms; none when there are too few blocks.

Why the guards: the profile-likelihood limit is exact only asymptotically, and maximum likelihood
is not regular for xi < -1 (the likelihood is unbounded there; the search stops at -1) nor where
the observed information is not positive definite. On such fits the GEV bound can be far too
low (a parent whose density diverges at its end point: 10% coverage at nominal 97%), so it is not
stated. The order statistic never depends on the model; a GEV bound below it would trust the
model over a distribution-free guarantee, so the stated bound is never below it.
"""

from __future__ import annotations

import functools
import math
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import jax
import numpy as np
import scipy.stats

from assay._disk_cache import cached_array, code_identity
from assay.certify import batched, gev_distribution, gev_likelihood
from assay.certify.batched import BatchFit, fit_gev_batch, profile_excess, quantile_upper_limit
from assay.certify.gev import order_statistic_index
from assay.certify.gev_distribution import gev_quantile, gev_sample
from assay.certify.records import Record

__all__ = [
    "RULES",
    "STATED_RULE",
    "StatedBound",
    "calibrated_crit",
    "calibration_levels",
    "clopper_pearson",
    "constant_bound",
    "guarded_bounds",
    "order_bounds",
    "rule_description",
]

STATED_RULE = "guarded"

RULES: Mapping[str, str] = {
    "guarded": (
        "stated: the calibrated GEV bound for a regular fit, never below the order statistic; "
        "the order statistic alone for an irregular fit"
    ),
    "calibrated": (
        "GEV profile-likelihood upper limit of the content quantile, critical value calibrated "
        "by parametric bootstrap, the largest over a confidence interval of xi (Berger-Boos)"
    ),
    "coherent": (
        "GEV profile-likelihood upper limit at the chi-square critical value (asymptotic; "
        "undercovers with few blocks or xi < -0.5)"
    ),
    "paper": (
        "the paper's rule: end point (xi < 0) or content quantile of the GEV whose parameters "
        "are each shifted to their confidence level"
    ),
    "order": (
        "Wilks' distribution-free order statistic of the maxima: exact for any continuous "
        "parent, absent when there are too few blocks"
    ),
    "pot": (
        "peaks over threshold: a generalized Pareto fit of every run above an automatic "
        "threshold, profile-likelihood bound on the same block-maximum quantile (not stated)"
    ),
}
"""Every bound rule, with one line saying what its number is. `STATED_RULE` is stated."""

_CAL_GRID = np.round(np.arange(-1.0, 2.0001, 0.1), 10)
"""Shapes at which the critical value is calibrated; between them it is interpolated."""
_CAL_REPLICATES = 1000
_REGULAR_XI = -0.5
"""Below this shape maximum likelihood is not regular (Smith 1985): the order statistic is
stated where it exists."""
_CAL_SEED = 20_221_115
"""The calibration's bootstrap key (fixed: a bound does not depend on any user key)."""
_XI_SHARE = 1.0 / 3.0
"""The share of the error budget 1 - confidence that `calibrated_crit` spends on the shape's
confidence interval; the rest goes to the signed root's quantile."""


def rule_description(rule: str) -> str:
    """The one-line meaning of `rule`'s number.

    Example:
        >>> rule_description("order").startswith("Wilks")
        True
    """
    if rule not in RULES:
        raise ValueError(f"unknown bound rule {rule!r}; expected one of {sorted(RULES)}")
    return RULES[rule]


@functools.cache
def _calibration_identity() -> str:
    """What the calibration's numbers depend on beyond their arguments: this module (its seed,
    replicates and grid), the batched fits and the GEV's distribution and likelihood."""
    return code_identity(sys.modules[__name__], batched, gev_distribution, gev_likelihood)


@functools.cache
def _grid_roots(index: int, n: int, content: float) -> np.ndarray:
    """The bootstrap's signed roots at shape `_CAL_GRID[index]`, sorted: computed once per
    process and kept on disk (`assay._disk_cache`) for the next."""
    name = f"calibration/{_calibration_identity()}/roots-n{n}-p{content!r}-i{index}"
    return cached_array(name, functools.partial(_bootstrap_roots, index, n, content))


def _bootstrap_roots(index: int, n: int, content: float) -> np.ndarray:
    """`_grid_roots` computed: 1,000 GEV(0, 1, xi) samples of `n` maxima, fitted."""
    xi = float(_CAL_GRID[index])
    key = jax.random.fold_in(jax.random.fold_in(jax.random.key(_CAL_SEED), n), index)
    with jax.enable_x64(True):
        data = np.asarray(gev_sample(key, 0.0, 1.0, xi, (_CAL_REPLICATES, n)))
        q_true = float(gev_quantile(content, 0.0, 1.0, xi))
    fits = fit_gev_batch(data)
    excess = profile_excess(fits, content, np.full(_CAL_REPLICATES, q_true))
    q_hat = np.asarray(
        gev_quantile(content, fits.mu, fits.sigma, fits.xi),
        dtype=np.float64,
    )
    return np.sort(np.sign(q_true - q_hat) * np.sqrt(2.0 * excess))


def _grid_crit(index: int, n: int, content: float, level: float) -> float:
    """The critical value (on the nll scale) at shape `_CAL_GRID[index]`: the roots' `level`
    quantile."""
    roots = _grid_roots(index, n, content)
    return max(float(np.quantile(roots, level, method="higher")), 0.0) ** 2 / 2.0


def _interpolated_crit(xi: float, n: int, content: float, level: float) -> float:
    """`_grid_crit` interpolated linearly in the shape; shapes outside the grid use its end."""
    position = float(np.clip((xi - _CAL_GRID[0]) / 0.1, 0.0, _CAL_GRID.size - 1))
    low = math.floor(position)
    high = min(low + 1, _CAL_GRID.size - 1)
    weight = position - low
    a = _grid_crit(low, n, content, level)
    if weight == 0.0 or high == low:
        return a
    return (1.0 - weight) * a + weight * _grid_crit(high, n, content, level)


def calibration_levels(confidence: float) -> tuple[float, float]:
    """How `calibrated_crit` spends the error budget 1 - `confidence`.

    Returns:
        (the two-sided level of the shape's confidence interval, the quantile level of the
        signed root): a third of the budget goes to the interval, the rest to the root.

    Example:
        >>> [round(level, 10) for level in calibration_levels(0.97)]
        [0.99, 0.98]
    """
    alpha = 1.0 - confidence
    return 1.0 - _XI_SHARE * alpha, 1.0 - (1.0 - _XI_SHARE) * alpha


def calibrated_crit(xi: float, xi_se: float, n: int, content: float, confidence: float) -> float:
    """The profile-likelihood rise at which the GEV bound covers at `confidence`.

    The signed root r of twice the rise of the profile at the true `content` quantile decides
    coverage (the bound holds exactly when r is at most the critical value), and its law
    depends only on the shape and the number `n` of maxima (not on location and scale). A
    parametric bootstrap at GEV(0, 1, xi) draws 1,000 samples of `n` maxima and takes r's
    quantiles, on a grid of shapes (step 0.1 over [-1, 2], each computed once per process),
    interpolated linearly between them.

    The true shape is unknown, and a critical value taken at the fitted shape alone inherits
    the fit's error (and the bootstrap's noise at that one grid point). So, after Berger and
    Boos (1994), the critical value is the largest over a confidence interval of the shape
    (Wald, `xi ± z·xi_se`, clipped to the grid) of the root's quantile, with the error budget
    split (`calibration_levels`): at 97% confidence, a 99% interval and the 98% quantile. If
    the bootstrap's quantiles were exact this covers at `confidence` whatever the true shape
    in the interval: the bound fails only when the shape is outside the interval (1%) or the
    root exceeds its 98% quantile at the true shape (2%).

    Args:
        xi: the fitted shape.
        xi_se: its standard error (finite, non-negative).
        n: the number of maxima.
        content: the quantile's probability.
        confidence: the coverage to reach.

    Returns:
        The rise on the negative log-likelihood scale (``r**2 / 2``).

    Example:
        >>> crit = calibrated_crit(0.0, 0.05, 200, 0.97, 0.97)
        >>> bool(crit >= calibrated_crit(0.0, 0.0, 200, 0.97, 0.97) > 0.5 * 1.88**2 * 0.9)
        True
    """
    if not (math.isfinite(xi_se) and xi_se >= 0.0):
        raise ValueError(f"xi_se must be finite and non-negative, got {xi_se!r}")
    interval, level = calibration_levels(confidence)
    z = float(scipy.stats.norm.ppf(0.5 + interval / 2.0))
    low, high = (
        float(np.clip(x, _CAL_GRID[0], _CAL_GRID[-1])) for x in (xi - z * xi_se, xi + z * xi_se)
    )
    n, content = int(n), float(content)
    # The interpolant's largest value over [low, high] is at an end or at a grid point inside.
    grid = _CAL_GRID
    inside = np.flatnonzero((grid > low) & (grid < high)).tolist()
    return max(
        _interpolated_crit(low, n, content, level),
        _interpolated_crit(high, n, content, level),
        *(_grid_crit(index, n, content, level) for index in inside),
    )


def order_bounds(data: np.ndarray, content: float, confidence: float) -> np.ndarray | None:
    """Wilks' order-statistic bound of each row of `data`, or None when rows are too short."""
    k = order_statistic_index(data.shape[-1], content, confidence)
    if k is None:
        return None
    return np.sort(data, axis=-1)[..., k - 1]


@dataclass(frozen=True)
class StatedBound(Record):
    """The stated bound of one set of maxima and why it is the one stated (`to_dict` and
    `from_dict` are `Record`'s).

    Attributes:
        bound: the stated bound (`None` when no rule gives one).
        rule: the rule whose number is stated: `"calibrated"`, `"order"` or `None`.
        reason: one sentence, e.g. "order statistic: the GEV fit is irregular, xi at -1".
        calibrated: the calibrated GEV bound (`None` for an irregular fit).
        order: the order-statistic bound (`None` with too few blocks).
        extrapolated: whether the stated number rests on the GEV model beyond what the
            order statistic reaches (too few blocks for a distribution-free bound).
        regular: whether the GEV fit is regular.
        crit: the calibrated critical value used (nll scale), `None` for an irregular fit.
    """

    bound: float | None
    rule: str | None
    reason: str
    calibrated: float | None
    order: float | None
    extrapolated: bool
    regular: bool
    crit: float | None


def _rows(fits: BatchFit, rows: np.ndarray) -> BatchFit:
    """The fits of some rows."""
    return BatchFit(**{name: getattr(fits, name)[rows] for name in fits.__dataclass_fields__})


def _irregularity(fits: BatchFit, row: int) -> str:
    xi = float(fits.xi[row])
    if xi <= -1.0 + 1e-6:
        return f"xi at the search limit -1 (xi-hat = {xi:.3g}; the likelihood is unbounded below)"
    if xi >= 2.0 - 1e-6:
        return f"xi at the search limit 2 (xi-hat = {xi:.3g})"
    return "the observed information is not positive definite or the fit did not converge"


def guarded_bounds(
    data: np.ndarray,
    content: float,
    confidence: float,
    *,
    fits: BatchFit | None = None,
    crit: Callable[[float, float, int, float, float], float] = calibrated_crit,
) -> list[StatedBound]:
    """The stated (`"guarded"`) bound of each row of `data` (rows: sets of block maxima).

    A row whose maxima are all one value (an atom, as for a saturated metric) gets
    `constant_bound`'s: no GEV can be fitted to it.

    Args:
        data: (B, n) block maxima, one certificate's maxima a row.
        content: the fraction of blocks the bound covers, in (0, 1).
        confidence: the confidence, in (0, 1).
        fits: the rows' batched fits when already computed (then no row may be constant).
        crit: the critical value function `crit(xi, xi_se, n, content, confidence)` (the
            calibration; a test may pass another).

    Returns:
        One `StatedBound` per row.

    Example:
        >>> from assay.certify.gev_distribution import gev_sample
        >>> x = np.asarray(gev_sample(jax.random.key(0), 0.0, 1.0, -0.2, (1, 200)))
        >>> stated = guarded_bounds(x, 0.97, 0.97)[0]
        >>> stated.rule in ("calibrated", "order"), stated.bound >= stated.order
        (True, True)
        >>> guarded_bounds(np.full((1, 200), 0.5), 0.97, 0.97)[0].reason[:35]
        'order statistic: all 200 block maxi'
    """
    data = np.asarray(data, dtype=np.float64)
    if data.ndim != 2:
        raise ValueError(f"data must be (B, n), got shape {data.shape}")
    if not 0.0 < content < 1.0:
        raise ValueError(f"content must be in (0, 1), got {content!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    constant = np.ptp(data, axis=1) == 0.0
    if fits is None and constant.any():
        varied = np.flatnonzero(~constant)
        stated = guarded_bounds(data[varied], content, confidence, crit=crit) if varied.size else []
        by_row = dict(zip(varied.tolist(), stated, strict=True))
        return [
            by_row[row] if row in by_row else constant_bound(data[row], content, confidence)
            for row in range(data.shape[0])
        ]
    n = data.shape[1]
    fits = fit_gev_batch(data) if fits is None else fits
    orders = order_bounds(data, content, confidence)
    # The GEV limit is computed only where it can be stated: a regular fit with xi-hat above
    # -1/2, or with too few blocks for the order statistic.
    needed = fits.regular & ((fits.xi > _REGULAR_XI) | (orders is None))
    crits = np.array(
        [
            crit(float(xi), float(se), n, content, confidence) if wanted else 0.0
            for xi, se, wanted in zip(fits.xi, fits.xi_se, needed, strict=True)
        ]
    )
    limits = np.full(data.shape[0], math.nan)
    if needed.any():
        rows = np.flatnonzero(needed)
        limits[rows] = quantile_upper_limit(_rows(fits, rows), content, crits[rows])
    return [
        _stated(
            order=None if orders is None else float(orders[row]),
            gev=float(limits[row]),
            crit=float(crits[row]),
            xi=float(fits.xi[row]),
            regular=bool(fits.regular[row]),
            why=_irregularity(fits, row),
            n=n,
            needed=_blocks_needed(content, confidence),
        )
        for row in range(data.shape[0])
    ]


def _stated(
    *,
    order: float | None,
    gev: float,
    crit: float,
    xi: float,
    regular: bool,
    why: str,
    n: int,
    needed: int,
) -> StatedBound:
    """Which number one certificate states, and why (see the module docstring)."""
    too_few = (
        f"{n} blocks are too few for a distribution-free bound at this content and "
        f"confidence (need {needed})"
    )
    if not regular:
        if order is None:
            return _no_bound(f"the GEV fit is irregular ({why}) and {too_few}")
        return _order_statistic(order, f"the GEV fit is irregular ({why})", regular=False)
    if xi <= _REGULAR_XI:
        if order is not None:
            return _order_statistic(
                order,
                f"xi-hat = {xi:.3g} <= {_REGULAR_XI}, where maximum likelihood is not regular "
                "(Smith 1985), so no GEV bound is computed",
                regular=True,
            )
        return _calibrated(
            gev,
            f"calibrated GEV bound, a model extrapolation: {too_few}, and xi-hat = {xi:.3g} "
            f"<= {_REGULAR_XI}, where maximum likelihood is not regular",
            order=None,
            crit=crit,
        )
    if order is None:
        return _calibrated(
            gev, f"calibrated GEV bound, a model extrapolation: {too_few}", order=None, crit=crit
        )
    if gev >= order:
        return _calibrated(
            gev,
            "calibrated GEV bound (the fit is regular; at or above the order statistic)",
            order=order,
            crit=crit,
        )
    return StatedBound(
        bound=order,
        rule="order",
        reason="order statistic: the calibrated GEV bound is below it, and a model bound is "
        "never stated below the distribution-free one (a guard against a GEV that does not yet "
        "fit small blocks)",
        calibrated=gev,
        order=order,
        extrapolated=False,
        regular=True,
        crit=crit,
    )


def _no_bound(reason: str) -> StatedBound:
    """No rule gives a bound: no regular GEV fit, and too few blocks for the order statistic."""
    return StatedBound(None, None, f"no bound: {reason}", None, None, True, False, None)


def _order_statistic(order: float, reason: str, *, regular: bool) -> StatedBound:
    """The order statistic stated alone: no GEV bound is computed."""
    return StatedBound(
        order, "order", f"order statistic: {reason}", None, order, False, regular, None
    )


def _calibrated(gev: float, reason: str, *, order: float | None, crit: float) -> StatedBound:
    """The calibrated GEV bound of a regular fit stated: a model extrapolation exactly when
    there are too few blocks for the order statistic."""
    return StatedBound(gev, "calibrated", reason, gev, order, order is None, True, crit)


def constant_bound(maxima: np.ndarray, content: float, confidence: float) -> StatedBound:
    """The stated bound when every block maximum is one value (a metric saturated at a limit).

    No GEV can be fitted to an atom; the order statistic, that value, is the distribution-free
    bound where there are enough blocks for one, and there is no bound otherwise.

    Args:
        maxima: the block maxima, all equal.
        content: the fraction of blocks the bound covers, in (0, 1).
        confidence: the confidence, in (0, 1).

    Returns:
        The `StatedBound`, with its reason.

    Example:
        >>> constant_bound(np.full(200, 0.5), 0.97, 0.97).bound
        0.5
        >>> constant_bound(np.full(20, 0.5), 0.97, 0.97).bound is None
        True
    """
    value = float(maxima[0])
    if order_bounds(maxima[None, :], content, confidence) is None:
        return _no_bound(
            f"all {maxima.size} block maxima equal {value:.6g} (an atom), so no GEV can be "
            "fitted, and they are too few for a distribution-free bound"
        )
    return _order_statistic(
        value,
        f"all {maxima.size} block maxima equal {value:.6g} (an atom, e.g. a saturated metric), "
        "so no GEV can be fitted",
        regular=False,
    )


def clopper_pearson(count: int, trials: int, level: float) -> tuple[float, float]:
    """The exact two-sided `level` Clopper-Pearson interval of a binomial probability.

    Example:
        >>> low, high = clopper_pearson(0, 1000, 0.95)
        >>> low, round(high, 5)
        (0.0, 0.00368)
    """
    if trials <= 0:
        return math.nan, math.nan
    alpha = (1.0 - level) / 2.0
    low = 0.0 if count == 0 else float(scipy.stats.beta.ppf(alpha, count, trials - count + 1))
    high = (
        1.0
        if count == trials
        else float(scipy.stats.beta.ppf(1 - alpha, count + 1, trials - count))
    )
    return low, high


@functools.cache
def _blocks_needed(content: float, confidence: float) -> int:
    """The fewest blocks for which the order-statistic bound exists (the maximum suffices)."""
    return math.ceil(math.log(1.0 - confidence) / math.log(content))


def _chi2_crit(confidence: float) -> float:
    return float(scipy.stats.chi2.ppf(2.0 * confidence - 1.0, 1)) / 2.0
