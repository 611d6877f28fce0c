"""Coverage of GEV tolerance bounds on parents whose block-maximum law is known exactly.

A certificate claims: with confidence ``confidence``, at least a fraction ``content`` of blocks
have their maximum below the bound B. For a parent CDF F and block size n the block maximum has
CDF F^n, so B holds exactly when ``F(B)^n >= content``, i.e. when B is at least the true
``content`` quantile ``F^{-1}(content^{1/n})``. Repeating the whole certificate many times, the
fraction of bounds that hold estimates the real confidence; a sound rule reaches ``confidence``.

The parents and their exact block maxima are in `assay.certify.coverage_parents`; this module
holds the studies: `coverage_study` (several bound rules on one parent, the stated one first)
and the batteries of the stated bound (`battery_cell`, `run_battery`).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import jax
import numpy as np

from assay._types import Key
from assay.certify.coverage_parents import PARENTS, Parent, _repetition_keys, exact_maxima
from assay.certify.fit_methods import FitMethod, choose_fit_method
from assay.certify.gev import fit_gev
from assay.certify.planning import TOP_VALUES
from assay.certify.pot import fit_pot, top_order_statistics
from assay.certify.rules import clopper_pearson, guarded_bounds

__all__ = [
    "BATTERIES",
    "PARENTS",
    "STUDY_RULES",
    "BatteryCell",
    "CoverageResult",
    "Parent",
    "RuleCoverage",
    "battery_cell",
    "coverage_study",
    "run_battery",
]

logger = logging.getLogger(__name__)

STUDY_RULES = ("guarded", "calibrated", "coherent", "paper", "order")
"""The rules `coverage_study` can measure: the stated one (`"guarded"`), the calibrated GEV
bound alone (where the stated rule computes it), and `GEVFit.bound`'s three."""
_FIT_RULES = ("coherent", "paper", "order")
"""The study's rules that `GEVFit.bound` computes from each repetition's own fit."""


@dataclass(frozen=True)
class RuleCoverage:
    """Coverage of one bound rule.

    Attributes:
        rule: the bound rule.
        holding: bounds that held.
        present: bounds computed (repetitions minus absent).
        absent: repetitions with no bound (e.g. the order rule with too few blocks).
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
        method: the GEV fitting method's name, ``"mle"`` or ``"bayes"``.
        true_quantile: the true ``content`` quantile of the block maximum.
        rules: rule name -> `RuleCoverage`.
        fit_options: the fitting method's options by name (`Bayes.settings()`; none for MLE).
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
    fit_options: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        d = {k: v for k, v in self.__dict__.items() if k != "rules"}
        d["rules"] = {k: v.to_dict() for k, v in self.rules.items()}
        return d


_TASKS_PER_DEVICE = 4
"""Repetitions are split into this many tasks per executor device."""


def _fit_bounds(
    context: dict[str, Any],
    item: tuple[np.ndarray, np.ndarray, tuple[FitMethod, tuple[str, ...], float, float, str]],
) -> dict[str, list[float | None]]:
    """Fit and bound each repetition's maxima (an executor task; `context` is unused)."""
    maxima, key_data, (method, rules, content, confidence, key_impl) = item
    bounds: dict[str, list[float | None]] = {rule: [] for rule in rules}
    if {"guarded", "calibrated"} & set(rules):
        for stated in guarded_bounds(maxima, content, confidence):
            if "guarded" in bounds:
                bounds["guarded"].append(stated.bound)
            if "calibrated" in bounds:
                bounds["calibrated"].append(stated.calibrated)
    fitted = [rule for rule in rules if rule in _FIT_RULES]
    for rep in range(maxima.shape[0] if fitted else 0):
        rep_key = jax.random.wrap_key_data(key_data[rep], impl=key_impl)
        fit_key = jax.random.fold_in(rep_key, 1) if method.needs_key else None
        fit = fit_gev(maxima[rep], method, key=fit_key)
        for rule in fitted:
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
    method: str | FitMethod = "mle",
    rules: Sequence[str] = STUDY_RULES,
    executor: Any = None,
) -> CoverageResult:
    """Fraction of certificates whose bound holds, on a parent with known block maxima.

    Each repetition draws ``blocks`` exact block maxima (``block_size`` draws each), fits a GEV
    and computes each rule's bound; a bound holds when ``F(B)^block_size >= content``. The
    stated rule, ``"guarded"``, is what a certificate states (`assay.certify.rules`); the others
    are measured beside it.

    Args:
        parent: a name in `PARENTS` or a `Parent`.
        key: JAX random key (repetition r uses ``fold_in(key, r)``).
        block_size: draws per block.
        blocks: block maxima per certificate.
        repetitions: number of certificates.
        content: bound content, in (0, 1].
        confidence: nominal confidence, in (0, 1).
        method: the fitting method, `MLE()` or `Bayes(...)`, or its name, ``"mle"`` or
            ``"bayes"`` (Bayes is slow: one NUTS run per repetition).
        rules: bound rules to evaluate, from `STUDY_RULES` (``"guarded"`` and
            ``"calibrated"`` are the maximum-likelihood rules of `assay.certify.rules` whatever
            the method; ``"coherent"`` is the method's own).
        executor: `None` fits every repetition here; an `assay.executors` executor (e.g.
            `RayExecutor`) fits groups of repetitions as tasks. The maxima are drawn here, so
            the result is identical on the same platform.

    Returns:
        A `CoverageResult`.

    Raises:
        ValueError: unknown parent, bad sizes, bad content/confidence/rule, or an unknown
            method.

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
    unknown = set(rules) - set(STUDY_RULES)
    if unknown or not rules:
        raise ValueError(f"rules must be some of {', '.join(STUDY_RULES)}, got {list(rules)!r}")
    chosen = choose_fit_method(method)

    keys = _repetition_keys(key, repetitions)
    maxima = exact_maxima(parent, key=key, repetitions=repetitions, blocks=blocks, n=block_size)
    q_true = parent.block_max_quantile(content, block_size)

    key_data = np.asarray(jax.random.key_data(keys))
    key_impl = str(jax.random.key_impl(keys))
    settings = (chosen, tuple(rules), content, confidence, key_impl)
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

    out = {rule: _rule_coverage(rule, bounds[rule], q_true) for rule in rules}
    return CoverageResult(
        parent=parent.name,
        block_size=block_size,
        blocks=blocks,
        repetitions=repetitions,
        content=content,
        confidence=confidence,
        method=chosen.name,
        true_quantile=q_true,
        rules=out,
        fit_options=chosen.settings(),
    )


# --- the battery --------------------------------------------------------------------------------

BATTERIES: dict[str, tuple[tuple[str, ...], tuple[int, ...], tuple[int, ...], int]] = {
    "quick": (
        ("uniform", "power-diverging", "saturated-normal", "normal", "pareto", "gev0.5"),
        (100,),
        (200,),
        100,
    ),
    "full": (tuple(PARENTS), (10, 100, 1000), (100, 200, 1000), 200),
    "pot": (
        (
            "uniform",
            "power-linear",
            "normal",
            "exponential",
            "lognormal",
            "pareto",
            "student-t3",
            "gev0.5",
        ),
        (100,),
        (200,),
        200,
    ),
}
"""Battery name -> (parents, block sizes, block counts, repetitions per cell)."""

POT_BATTERIES = frozenset({"pot"})
"""Batteries whose cells also bound each certificate with the threshold model (`fit_pot`) on
the same simulated blocks: each block's `POT_TOP` largest runs are drawn exactly, and the block
method fits their first column (the maxima)."""

POT_TOP = TOP_VALUES
"""Runs kept per block for the threshold model, as a certificate's sampler keeps them."""


@dataclass(frozen=True)
class BatteryCell:
    """The stated bound's coverage on one parent at one block size and block count.

    Attributes:
        parent: parent name.
        xi: the parent's limiting shape of block maxima.
        block_size: draws per block.
        blocks: block maxima per certificate.
        repetitions: certificates.
        true_quantile: the true `content` quantile of the block maximum.
        stated: coverage of the stated (`"guarded"`) bound.
        calibrated: coverage of the calibrated GEV bound alone (regular fits only).
        order: coverage of the order-statistic bound (absent with too few blocks).
        rules_used: how often each rule's number was the stated one (`"none"`: no bound).
        seconds: time the cell took.
        pot: coverage of the threshold model's bound on the same blocks (`POT_BATTERIES`
            only; None elsewhere).
    """

    parent: str
    xi: float
    block_size: int
    blocks: int
    repetitions: int
    true_quantile: float
    stated: RuleCoverage
    calibrated: RuleCoverage
    order: RuleCoverage
    rules_used: dict[str, int]
    seconds: float
    pot: RuleCoverage | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        d = dict(self.__dict__)
        for name in ("stated", "calibrated", "order"):
            d[name] = getattr(self, name).to_dict()
        d["pot"] = None if self.pot is None else self.pot.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BatteryCell:
        """Inverse of `to_dict`."""
        values = dict(d)
        for name in ("stated", "calibrated", "order"):
            values[name] = RuleCoverage(**d[name])
        values["pot"] = None if d.get("pot") is None else RuleCoverage(**d["pot"])
        return cls(**values)


def _rule_coverage(rule: str, bounds: Sequence[float | None], truth: float) -> RuleCoverage:
    """How often one rule's bounds (`None`: absent) held against the true quantile."""
    present = np.array([b for b in bounds if b is not None], dtype=np.float64)
    holding = int(np.sum(present >= truth))
    ci_lo, ci_hi = clopper_pearson(holding, present.size, 0.95)
    finite = present[np.isfinite(present)]
    ratio = float(np.nanmedian(present / truth)) if finite.size and truth != 0 else math.nan
    return RuleCoverage(
        rule=rule,
        holding=holding,
        present=int(present.size),
        absent=len(bounds) - int(present.size),
        fraction=holding / present.size if present.size else math.nan,
        ci_low=ci_lo,
        ci_high=ci_hi,
        median_ratio=ratio,
    )


def battery_cell(
    parent: str,
    *,
    key: Key,
    block_size: int,
    blocks: int,
    repetitions: int,
    content: float = 0.97,
    confidence: float = 0.97,
    pot: bool = False,
) -> BatteryCell:
    """The stated bound's coverage on one parent, block size and block count.

    With `pot`, each certificate's blocks are simulated as their `POT_TOP` largest runs (drawn
    exactly, `top_order_statistics`; repetition r from fold_in(key, r)), the stated bound is
    fitted to their maxima and the threshold model (`fit_pot`) to every kept run, so the two
    bound the same quantity from the same simulations. Without it only the maxima are drawn
    (`exact_maxima`).

    Example:
        >>> cell = battery_cell(
        ...     "gev0", key=jax.random.key(0), block_size=10, blocks=50, repetitions=4
        ... )
        >>> cell.stated.present + cell.stated.absent
        4
    """
    if parent not in PARENTS:
        raise ValueError(f"unknown parent {parent!r}; the known parents are {sorted(PARENTS)}")
    began = time.perf_counter()
    law = PARENTS[parent]
    if pot:
        tops = [
            top_order_statistics(
                rep_key,
                blocks=blocks,
                block_size=block_size,
                k=min(POT_TOP, block_size),
                tail_quantile=law.tail_quantile,
            )
            for rep_key in _repetition_keys(key, repetitions)
        ]
        maxima = np.stack([top[:, 0] for top in tops])
    else:
        maxima = exact_maxima(law, key=key, repetitions=repetitions, blocks=blocks, n=block_size)
    truth = law.block_max_quantile(content, block_size)
    results = guarded_bounds(maxima, content, confidence)
    used = {"calibrated": 0, "order": 0, "none": 0}
    for result in results:
        used[result.rule or "none"] += 1
    pot_bounds = [_pot_bound(top, block_size, content, confidence) for top in tops] if pot else []
    return BatteryCell(
        parent=parent,
        xi=law.xi,
        block_size=block_size,
        blocks=blocks,
        repetitions=repetitions,
        true_quantile=truth,
        stated=_rule_coverage("guarded", [result.bound for result in results], truth),
        calibrated=_rule_coverage("calibrated", [result.calibrated for result in results], truth),
        order=_rule_coverage("order", [result.order for result in results], truth),
        rules_used=used,
        seconds=time.perf_counter() - began,
        pot=_rule_coverage("pot", pot_bounds, truth) if pot else None,
    )


def _pot_bound(top: np.ndarray, block_size: int, content: float, confidence: float) -> float | None:
    """The threshold model's bound as a certificate reports it: its value for a regular fit,
    else none."""
    try:
        result = fit_pot(top, block_size=block_size, confidence=confidence).bound(
            content, confidence
        )
    except ValueError:
        return None
    return result.value if result.regular else None


def cell_name(parent: str, block_size: int, blocks: int) -> str:
    """The battery's name of a cell, e.g. ``"uniform/100x200"`` (block size x blocks)."""
    return f"{parent}/{block_size}x{blocks}"


def run_battery(
    name: str,
    *,
    key: Key,
    content: float = 0.97,
    confidence: float = 0.97,
    done: Mapping[str, BatteryCell] | None = None,
    on_cell: Callable[[str, BatteryCell], None] | None = None,
) -> dict[str, BatteryCell]:
    """Run a coverage battery (`BATTERIES`): the stated bound on every parent and size.

    Cell i uses `fold_in(key, i)` in the battery's order, so a cell's numbers do not depend on
    which cells ran before. Cells in `done` are kept as they are (resume); `on_cell(name,
    cell)` is called after each new cell (to save progress).
    """
    if name not in BATTERIES:
        raise ValueError(f"unknown battery {name!r}; expected one of {sorted(BATTERIES)}")
    parents, sizes, counts, repetitions = BATTERIES[name]
    cells: dict[str, BatteryCell] = dict(done or {})
    index = 0
    for parent in parents:
        for block_size in sizes:
            for blocks in counts:
                label = cell_name(parent, block_size, blocks)
                if label not in cells:
                    cell = battery_cell(
                        parent,
                        key=jax.random.fold_in(key, index),
                        block_size=block_size,
                        blocks=blocks,
                        repetitions=repetitions,
                        content=content,
                        confidence=confidence,
                        pot=name in POT_BATTERIES,
                    )
                    cells[label] = cell
                    if on_cell is not None:
                        on_cell(label, cell)
                    logger.info("battery cell %s: coverage %.3f", label, cell.stated.fraction)
                index += 1
    return cells
