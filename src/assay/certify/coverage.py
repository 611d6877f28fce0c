"""Coverage of GEV tolerance bounds on parents whose block-maximum law is known exactly.

A certificate claims: with confidence ``confidence``, at least a fraction ``content`` of blocks
have their maximum below the bound B. For a parent CDF F and block size n the block maximum has
CDF F^n, so B holds exactly when ``F(B)^n >= content``, i.e. when B is at least the true
``content`` quantile ``F^{-1}(content^{1/n})``. Repeating the whole certificate many times, the
fraction of bounds that hold estimates the real confidence; a sound rule reaches ``confidence``.

Block maxima are drawn exactly by inversion, ``M = F^{-1}(U^{1/n})``, evaluated through
``log U / n`` so that the tail is accurate for large n.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np
import scipy.special
import scipy.stats

from assay._types import Key
from assay.certify.gev import Rule, fit_gev

__all__ = ["PARENTS", "CoverageResult", "Parent", "RuleCoverage", "coverage_study"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Parent:
    """A parent distribution given by its upper-tail quantile.

    Attributes:
        name: identifier.
        tail_quantile: ``s -> F^{-1}(1 - s)`` for survival probabilities s in (0, 1],
            vectorised; taking s rather than p keeps the far tail exact.
        xi: the block maxima's limiting GEV shape (for reference).
    """

    name: str
    tail_quantile: Callable[[np.ndarray], np.ndarray]
    xi: float

    def block_maxima(self, log_u: np.ndarray, n: int) -> np.ndarray:
        """Exact block maxima ``F^{-1}(U^{1/n})`` from ``log U`` (U uniform on (0, 1))."""
        return self.tail_quantile(-np.expm1(log_u / n))

    def block_max_quantile(self, p: float, n: int) -> float:
        """True ``p`` quantile of the maximum of n draws: ``F^{-1}(p^{1/n})``."""
        return (
            float(self.tail_quantile(np.asarray(-math.expm1(math.log(p) / n))))
            if p < 1
            else (float(self.tail_quantile(np.asarray(0.0))))
        )


def _gev_tail(xi: float) -> Callable[[np.ndarray], np.ndarray]:
    def q(s: np.ndarray) -> np.ndarray:
        # GEV(0, 1, xi) quantile at p = 1 - s: ((-log p)^(-xi) - 1) / xi.
        with np.errstate(divide="ignore"):
            y = -np.log1p(-s)
            if xi == 0.0:
                return -np.log(y)
            return np.expm1(-xi * np.log(y)) / xi

    return q


def _pareto_tail(s: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return s ** (-1.0 / 3.0)


def _exp_tail(s: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return -np.log(s)


PARENTS: dict[str, Parent] = {
    "uniform": Parent("uniform", lambda s: 1.0 - s, -1.0),
    "normal": Parent("normal", lambda s: -scipy.special.ndtri(s), 0.0),
    "exponential": Parent("exponential", _exp_tail, 0.0),
    "pareto": Parent("pareto", _pareto_tail, 1.0 / 3.0),
    "gev-0.3": Parent("gev-0.3", _gev_tail(-0.3), -0.3),
    "gev0": Parent("gev0", _gev_tail(0.0), 0.0),
    "gev0.2": Parent("gev0.2", _gev_tail(0.2), 0.2),
}
"""Parents with exactly known block maxima: pareto has tail index alpha = 3 (x >= 1);
the gev parents are GEV(0, 1, xi), whose block maxima are again GEV."""


@dataclass(frozen=True)
class RuleCoverage:
    """Coverage of one bound rule.

    Attributes:
        rule: the bound rule.
        holding: bounds that held.
        present: bounds computed (repetitions minus absent).
        absent: repetitions with no bound (order rule with too few blocks).
        fraction: holding / present (NaN when none present).
        ci_low: Clopper-Pearson 95% lower limit of the coverage.
        ci_high: Clopper-Pearson 95% upper limit.
        median_ratio: median of B / true content quantile (how far above the truth).
    """

    rule: str
    holding: int
    present: int
    absent: int
    fraction: float
    ci_low: float
    ci_high: float
    median_ratio: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return dict(self.__dict__)


@dataclass(frozen=True)
class CoverageResult:
    """Outcome of `coverage_study`.

    Attributes:
        parent: parent name.
        block_size: draws per block (n).
        blocks: block maxima per certificate.
        repetitions: independent certificates.
        content: the bound's content.
        confidence: the bound's nominal confidence.
        method: GEV fitting method.
        true_quantile: the true ``content`` quantile of the block maximum.
        rules: rule name -> `RuleCoverage`.
    """

    parent: str
    block_size: int
    blocks: int
    repetitions: int
    content: float
    confidence: float
    method: str
    true_quantile: float
    rules: dict[str, RuleCoverage]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        d = {k: v for k, v in self.__dict__.items() if k != "rules"}
        d["rules"] = {k: v.to_dict() for k, v in self.rules.items()}
        return d


def _clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    if n == 0:
        return math.nan, math.nan
    a = (1.0 - level) / 2.0
    lo = 0.0 if k == 0 else float(scipy.stats.beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(scipy.stats.beta.ppf(1.0 - a, k + 1, n - k))
    return lo, hi


_TASKS_PER_DEVICE = 4
"""Repetitions are split into this many tasks per executor device."""


def _fit_bounds(
    context: dict[str, Any],
    item: tuple[np.ndarray, np.ndarray, tuple[str, tuple[str, ...], float, float, str]],
) -> dict[str, list[float | None]]:
    """Fit and bound each repetition's maxima (an executor task; `context` is unused)."""
    maxima, key_data, (method, rules, content, confidence, key_impl) = item
    bounds: dict[str, list[float | None]] = {rule: [] for rule in rules}
    for rep in range(maxima.shape[0]):
        rep_key = jax.random.wrap_key_data(key_data[rep], impl=key_impl)
        fit = fit_gev(
            maxima[rep],
            method,  # type: ignore[arg-type]
            key=jax.random.fold_in(rep_key, 1) if method == "bayes" else None,
        )
        for rule in rules:
            bounds[rule].append(fit.bound(content, confidence, rule))  # type: ignore[arg-type]
        logger.debug("coverage repetition %d of a task done", rep)
    return bounds


def coverage_study(
    parent: str | Parent,
    *,
    key: Key,
    block_size: int = 1000,
    blocks: int = 200,
    repetitions: int = 100,
    content: float = 0.97,
    confidence: float = 0.97,
    method: str = "mle",
    rules: Sequence[Rule] = ("coherent", "paper", "order"),
    executor: Any = None,
) -> CoverageResult:
    """Fraction of certificates whose bound holds, on a parent with known block maxima.

    Each repetition draws ``blocks`` exact block maxima (``block_size`` draws each), fits a GEV
    and computes each rule's bound; a bound holds when ``F(B)^block_size >= content``.

    Args:
        parent: a name in `PARENTS` or a `Parent`.
        key: JAX random key (repetition r uses ``fold_in(key, r)``).
        block_size: draws per block.
        blocks: block maxima per certificate.
        repetitions: number of certificates.
        content: bound content, in (0, 1].
        confidence: nominal confidence, in (0, 1).
        method: ``"mle"`` or ``"bayes"`` (Bayes is slow: one NUTS run per repetition).
        rules: bound rules to evaluate.
        executor: `None` fits every repetition here; an `assay.executors` executor (e.g.
            `RayExecutor`) fits groups of repetitions as tasks. The maxima are drawn here, so
            the result is identical on the same platform.

    Returns:
        A `CoverageResult`.

    Raises:
        ValueError: unknown parent, bad sizes, or bad content/confidence/rule.

    Example:
        >>> r = coverage_study("gev0", key=jax.random.key(0), repetitions=5, rules=("paper",))
        >>> r.rules["paper"].present
        5
    """
    if isinstance(parent, str):
        if parent not in PARENTS:
            raise ValueError(f"unknown parent {parent!r}; expected one of {sorted(PARENTS)}")
        parent = PARENTS[parent]
    for name, val, lo in (
        ("block_size", block_size, 1),
        ("blocks", blocks, 10),
        ("repetitions", repetitions, 1),
    ):
        if not isinstance(val, int) or val < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {val!r}")
    if not (0.0 < content <= 1.0) or not (0.0 < confidence < 1.0):
        raise ValueError(
            f"content must be in (0, 1] and confidence in (0, 1), got {content!r}, {confidence!r}"
        )
    unknown = set(rules) - {"coherent", "paper", "order"}
    if unknown:
        raise ValueError(f"unknown rules {sorted(unknown)}; expected coherent, paper or order")
    if method not in ("mle", "bayes"):
        raise ValueError(f"method must be 'mle' or 'bayes', got {method!r}")

    with jax.enable_x64(True):
        keys = jax.vmap(lambda r: jax.random.fold_in(key, r))(np.arange(repetitions))
        u = jax.vmap(
            lambda k: jax.random.uniform(
                k, (blocks,), dtype=np.float64, minval=np.finfo(np.float64).tiny
            )
        )(keys)
        log_u = np.log(np.asarray(u))
    maxima = parent.block_maxima(log_u, block_size)
    q_true = parent.block_max_quantile(content, block_size)

    key_data = np.asarray(jax.random.key_data(keys))
    key_impl = str(jax.random.key_impl(keys))
    settings = (method, tuple(rules), content, confidence, key_impl)
    bounds: dict[str, list[float | None]] = {r: [] for r in rules}
    if executor is None:
        parts = [_fit_bounds({}, (maxima, key_data, settings))]
    else:
        if not callable(getattr(executor, "map", None)):
            raise ValueError(f"executor must be None or an assay executor, got {executor!r}")
        size = -(-repetitions // (executor.devices * _TASKS_PER_DEVICE))
        items = [
            (maxima[first : first + size], key_data[first : first + size], settings)
            for first in range(0, repetitions, size)
        ]
        parts = executor.map(_fit_bounds, items)
    for part in parts:
        for rule in rules:
            bounds[rule].extend(part[rule])

    out: dict[str, RuleCoverage] = {}
    for rule in rules:
        present = np.array([b for b in bounds[rule] if b is not None], dtype=np.float64)
        holding = int(np.sum(present >= q_true))
        ci_lo, ci_hi = _clopper_pearson(holding, present.size)
        ratio = float(np.nanmedian(present / q_true)) if np.any(np.isfinite(present)) else math.nan
        out[rule] = RuleCoverage(
            rule=rule,
            holding=holding,
            present=int(present.size),
            absent=repetitions - int(present.size),
            fraction=holding / present.size if present.size else math.nan,
            ci_low=ci_lo,
            ci_high=ci_hi,
            median_ratio=ratio,
        )
    return CoverageResult(
        parent=parent.name,
        block_size=block_size,
        blocks=blocks,
        repetitions=repetitions,
        content=content,
        confidence=confidence,
        method=method,
        true_quantile=q_true,
        rules=out,
    )
