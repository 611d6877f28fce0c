"""Threshold choice for the peaks-over-threshold model: candidates and their stability table.

`_candidates` lists up to 20 thresholds of the pooled kept runs, from about 50 exceedances down
to the lowest the kept runs allow; `_stability` fits the GPD above each (`StabilityTable`, the
data of a parameter-stability plot, Coles 2001, sec. 4.3.1); `_choose` reads the table by the
rule `_RULE` states: the lowest threshold whose shape agrees with those of every higher one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.stats
from jaxtyping import Bool, Float, Int

from assay.certify.pot_gpd import _GPD, _fit_gpd
from assay.certify.records import Record

__all__ = ["StabilityTable"]

_MIN_EXCEEDANCES = 30
"""Fewest exceedances a fit accepts: a two-parameter tail fit on fewer is mostly noise."""

_GRID_TOP = 50
"""Exceedances above the highest candidate threshold of the automatic choice."""

_GRID_SIZE = 20
"""Candidate thresholds of the automatic choice (geometrically spaced in the count N_u)."""

_LOWEST_EXPONENT = 2.0 / 3.0
"""The lowest candidate leaves at most ``N^(2/3)`` runs above it (and at least ``_GRID_TOP``):
the order of the mean-squared-error optimal number of upper order statistics for tail
estimators when the second-order parameter is rho = -1 (Hall & Welsh 1985). Lower thresholds
bias slowly converging tails: for normal runs in blocks of 100 (200 blocks) the lowest
threshold the kept runs allow (about 1,500 exceedances) gave 90% coverage of the 97% bound
and 670 exceedances 94% (600 repetitions each), at a cost of 3% in the bound for exactly GPD
tails."""

_RULE = (
    "lowest candidate threshold whose shape estimate lies inside the Wald interval of the shape "
    "at every higher regular candidate, each interval at level 1 - (1 - confidence) / (m - 1) "
    "for m regular candidates (Bonferroni: z = {z:.3g} here), so that a tail that is GPD above "
    "the lowest candidate moves the choice with probability at most 1 - confidence; the "
    "estimates above a valid threshold agree up to sampling variability (Coles 2001, "
    "sec. 4.3.1, parameter-stability plots)"
)


@dataclass(frozen=True, eq=False)
class StabilityTable(Record):
    """GPD fits over candidate thresholds: the data of a parameter-stability plot.

    Row j is the fit to the exceedances of ``threshold[j]`` (ascending). The modified scale
    ``sigma* = sigma - xi u`` does not depend on the threshold when the GPD holds, nor does
    ``xi``; intervals are two-sided Wald intervals at ``confidence`` (delta method for sigma*),
    NaN where the fit is not regular.

    Attributes:
        threshold: candidate thresholds u, ascending.
        exceedances: N_u, runs above each (strictly).
        xi: shape estimates.
        se_xi: their standard errors.
        xi_low: lower interval limits of xi.
        xi_high: upper interval limits of xi.
        sigma_star: modified scale estimates.
        se_sigma_star: their standard errors.
        sigma_star_low: lower interval limits of sigma*.
        sigma_star_high: upper interval limits of sigma*.
        regular: whether each fit was regular (see `POTFit.regular`).
        confidence: level of the intervals.
        chosen: index of the threshold `fit_pot` chose, None when the user gave one.
        rule: the selection rule, in words.
    """

    threshold: Float[np.ndarray, " m"]
    exceedances: Int[np.ndarray, " m"]
    xi: Float[np.ndarray, " m"]
    se_xi: Float[np.ndarray, " m"]
    xi_low: Float[np.ndarray, " m"]
    xi_high: Float[np.ndarray, " m"]
    sigma_star: Float[np.ndarray, " m"]
    se_sigma_star: Float[np.ndarray, " m"]
    sigma_star_low: Float[np.ndarray, " m"]
    sigma_star_high: Float[np.ndarray, " m"]
    regular: Bool[np.ndarray, " m"]
    confidence: float
    chosen: int | None
    rule: str


_ESTIMATES = (
    "xi",
    "se_xi",
    "xi_low",
    "xi_high",
    "sigma_star",
    "se_sigma_star",
    "sigma_star_low",
    "sigma_star_high",
)
"""The table's columns of estimates, in the order `_estimates` gives a row of them."""


def _candidates(pooled: np.ndarray, u_min: float, n_total: int) -> list[tuple[float, int]]:
    """Candidate (u, N_u), ascending in u; ``pooled`` is sorted descending."""
    usable = int(np.sum(pooled >= u_min))  # values that may serve as a threshold
    m_max = min(usable - 1, max(_GRID_TOP, int(n_total**_LOWEST_EXPONENT)))
    m_min = min(_GRID_TOP, m_max)
    if m_max < _MIN_EXCEEDANCES:
        return []
    counts = np.unique(np.round(np.geomspace(m_min, m_max, _GRID_SIZE)).astype(np.int64))
    out: dict[float, int] = {}
    for m in counts:
        u = float(pooled[m])
        n_u = int(np.sum(pooled > u))
        if n_u >= _MIN_EXCEEDANCES:
            out[u] = n_u
    return sorted(out.items())


def _wald(est: float, se: float, z: float) -> tuple[float, float]:
    if not math.isfinite(se):
        return math.nan, math.nan
    return est - z * se, est + z * se


def _estimates(u: float, fit: _GPD | None, z: float) -> tuple[float, ...]:
    """One row of the table's estimates (`_ESTIMATES`), NaN where the fit failed, at ``z``."""
    if fit is None:
        return (math.nan,) * len(_ESTIMATES)
    se_xi = math.sqrt(fit.cov[1, 1]) if fit.regular else math.nan
    ss = fit.sigma - fit.xi * u
    var_ss = fit.cov[0, 0] - 2.0 * u * fit.cov[0, 1] + u * u * fit.cov[1, 1]
    se_ss = math.sqrt(var_ss) if fit.regular and var_ss >= 0 else math.nan
    return (fit.xi, se_xi, *_wald(fit.xi, se_xi, z), ss, se_ss, *_wald(ss, se_ss, z))


def _stability(
    pooled: np.ndarray, cands: list[tuple[float, int]], confidence: float
) -> tuple[StabilityTable, list[_GPD | None]]:
    """Fit every candidate, from the highest down (each warm-started from the one above)."""
    z = float(scipy.stats.norm.ppf(0.5 + confidence / 2.0))
    fits: list[_GPD | None] = [None] * len(cands)
    size = max((c[1] for c in cands), default=0)
    warm: np.ndarray | None = None
    for j in range(len(cands) - 1, -1, -1):
        u, n_u = cands[j]
        excess = pooled[:n_u] - u
        if np.ptp(excess) == 0.0:
            continue
        try:
            fit = _fit_gpd(excess, warm, size)
        except ValueError:
            continue
        fits[j] = fit
        sigma_star = fit.sigma - fit.xi * u
        if j > 0:
            next_u = cands[j - 1][0]
            warm = np.array([sigma_star + fit.xi * next_u, fit.xi])
    rows = [_estimates(u, fit, z) for (u, _), fit in zip(cands, fits, strict=True)]
    columns = np.array(rows, dtype=np.float64).reshape(len(cands), len(_ESTIMATES)).T
    table = StabilityTable(
        threshold=np.array([c[0] for c in cands], dtype=np.float64),
        exceedances=np.array([c[1] for c in cands], dtype=np.int64),
        **{name: np.array(column) for name, column in zip(_ESTIMATES, columns, strict=True)},
        regular=np.array([fit is not None and fit.regular for fit in fits], dtype=bool),
        confidence=confidence,
        chosen=None,
        rule=_RULE.format(z=math.nan),
    )
    return table, fits


def _choose(table: StabilityTable, fits: list[_GPD | None]) -> tuple[int, list[str], float]:
    """Index chosen by the stability rule (see `_RULE`), warnings, and the rule's z."""
    regular = np.flatnonzero(table.regular)
    z = float(
        scipy.stats.norm.ppf(1.0 - (1.0 - table.confidence) / (2.0 * max(regular.size - 1, 1)))
    )
    if regular.size == 0:
        fitted = [j for j, f in enumerate(fits) if f is not None]
        if not fitted:
            raise ValueError(
                "no candidate threshold could be fitted: the excesses are constant (an atom in "
                "the metric) at every candidate, so the kept runs show no continuous tail"
            )
        return (
            fitted[0],
            ["No candidate threshold gave a regular GPD fit; the lowest one fitted was used."],
            z,
        )
    for j in regular:
        higher = regular[regular > j]
        if bool(np.all(np.abs(table.xi[higher] - table.xi[j]) <= z * table.se_xi[higher])):
            if j == regular[-1] and regular.size > 1:
                return (
                    int(j),
                    [
                        "No candidate threshold below the highest has a shape estimate consistent "
                        "with all the estimates above it; the highest candidate was used. The tail "
                        "may not be GPD-like in the observed range."
                    ],
                    z,
                )
            return int(j), [], z
    return int(regular[-1]), [], z  # not reached: the highest regular candidate qualifies
