"""The terms of a risk measure: `Mean`, `Variance` and `CVaR` of one metric over N runs.

Each term is a frozen dataclass and a JAX function of the N per-run values of its metric; its
`str` is its text in the syntax of `assay.risk.parse_risk`. The exact and smooth CVaR and the
bound between them are in docs/risk.md.
"""

from __future__ import annotations

import abc
import math
import re
from dataclasses import dataclass
from fractions import Fraction
from typing import ClassVar

import jax
import jax.numpy as jnp

from assay._text import format_number, real
from assay._types import Scalar, Vector

__all__ = ["CVaR", "Mean", "Term", "Variance"]

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_BISECTION_STEPS = 100  # halves the bracket below float64 resolution even at range/tau = 2**45


def _check_metric(metric: object) -> str:
    if not isinstance(metric, str) or not _NAME.match(metric):
        raise ValueError(
            f"metric must be the name of a metric, an identifier such as 'cost' or "
            f"'max_estimation_error', got {metric!r}"
        )
    return metric


class Term(abc.ABC):
    """One term of a risk measure: a function of the N per-run values of one metric.

    The terms are `Mean`, `Variance` and `CVaR`; each is a frozen dataclass with a `metric`
    and prints (`str`) as its text in the syntax of `parse_risk`.

    Example:
        >>> from assay.risk import CVaR, Mean, Term
        >>> isinstance(Mean(), Term), str(CVaR(0.99, "max_estimation_error"))
        (True, 'cvar(0.99, max_estimation_error)')
    """

    metric: str
    _order: ClassVar[int]

    @abc.abstractmethod
    def __call__(self, values: Vector) -> Scalar:
        """The term's value on the per-run values of its metric, a vector of shape (N,)."""

    def _key(self) -> tuple[int, bool, str, float, float]:
        """The canonical order of terms: means, variances, CVaRs; the cost first in each."""
        return (self._order, self.metric != "cost", self.metric, 0.0, 0.0)

    def _argument(self) -> str:
        return "" if self.metric == "cost" else f"({self.metric})"


@dataclass(frozen=True)
class Mean(Term):
    """The sample mean of a metric over the runs: sum_i x_i / N.

    Args:
        metric: the metric's name ("cost" or one of the problem's metrics).

    Example:
        >>> from assay.risk import Mean
        >>> float(Mean()(jnp.array([1.0, 2.0, 6.0]))), str(Mean("error"))
        (3.0, 'mean(error)')
    """

    metric: str = "cost"
    _order: ClassVar[int] = 0

    def __post_init__(self) -> None:
        _check_metric(self.metric)

    def __call__(self, values: Vector) -> Scalar:
        """The mean of `values`, shape (N,)."""
        return jnp.mean(values)

    def __str__(self) -> str:
        return "mean" + self._argument()


def unbiased_variance(values: Vector, mean: Scalar) -> Scalar:
    """The unbiased variance of `values` about their `mean`, written as
    `assay.problem.variance_regularized` writes it (a `Risk` reuses the mean of its `Mean`).

    Example:
        >>> values = jnp.array([1.0, 3.0])
        >>> float(unbiased_variance(values, jnp.mean(values)))
        2.0
    """
    if values.shape[0] > 1:
        return jnp.sum((values - mean) ** 2) / (values.shape[0] - 1)
    return jnp.zeros_like(mean)


@dataclass(frozen=True)
class Variance(Term):
    """The unbiased sample variance of a metric: sum_i (x_i - mean)^2 / (N - 1), 0 for N = 1.

    It is computed exactly as `assay.problem.variance_regularized` computes it, so that
    `mean() + w * variance()` of the cost is that objective to the bit.

    Args:
        metric: the metric's name ("cost" or one of the problem's metrics).

    Example:
        >>> from assay.risk import Variance
        >>> float(Variance()(jnp.array([1.0, 3.0]))), float(Variance()(jnp.array([5.0])))
        (2.0, 0.0)
    """

    metric: str = "cost"
    _order: ClassVar[int] = 1

    def __post_init__(self) -> None:
        _check_metric(self.metric)

    def __call__(self, values: Vector) -> Scalar:
        """The variance of `values`, shape (N,)."""
        return unbiased_variance(values, jnp.mean(values))

    def __str__(self) -> str:
        return "variance" + self._argument()


@dataclass(frozen=True)
class CVaR(Term):
    """The conditional value at risk: the mean of the worst (largest) 1 - alpha of the runs.

    Exact (Rockafellar-Uryasev on the empirical distribution): with m = N (1 - alpha) and
    k = floor(m), CVaR = (sum of the k largest values + (m - k) * the (k+1)-th largest) / m,
    which is min_t t + mean((x - t)+) / (1 - alpha). It is differentiable wherever the values
    have no ties at the tail's boundary (almost everywhere).

    Smooth (`smooth=tau`): (x)+ is replaced by tau * softplus(x / tau) in that minimum, whose
    minimizing t is found by bisection; the value is smooth in the values, and

        CVaR <= smooth CVaR <= CVaR + tau * log(2) / (1 - alpha).

    Its first derivatives are exact (the envelope theorem: t is held fixed at its optimum);
    second derivatives are not taken through the bisection.

    Args:
        alpha: the level, in (0, 1); 0.99 averages the worst 1% of the runs.
        metric: the metric's name ("cost" or one of the problem's metrics).
        smooth: None for the exact form, or the temperature tau > 0 of the smooth one, in the
            metric's units.

    Example:
        >>> from assay.risk import CVaR
        >>> values = jnp.arange(1.0, 11.0)  # 1 .. 10
        >>> float(CVaR(0.8)(values)), float(CVaR(0.75)(values))  # worst 2, worst 2.5 runs
        (9.5, 9.2)
        >>> smooth = float(CVaR(0.8, smooth=0.01)(values))
        >>> bool(9.5 <= smooth <= 9.5 + 0.01 * np.log(2) / 0.2)
        True
    """

    alpha: float
    metric: str = "cost"
    smooth: float | None = None
    _order: ClassVar[int] = 2

    def __post_init__(self) -> None:
        alpha = real(self.alpha, "alpha")
        if not 0.0 < alpha < 1.0:
            raise ValueError(
                f"alpha must be in (0, 1), got {self.alpha!r}: cvar(0.99) averages the worst "
                "1% of the runs"
            )
        object.__setattr__(self, "alpha", alpha)
        _check_metric(self.metric)
        if self.smooth is not None:
            tau = real(self.smooth, "smooth")
            if tau <= 0.0:
                raise ValueError(
                    f"smooth must be a positive temperature (in the metric's units) or None "
                    f"for the exact CVaR, got {self.smooth!r}"
                )
            object.__setattr__(self, "smooth", tau)

    @property
    def level(self) -> float:
        """1 - alpha, the fraction of the runs in the tail, from alpha's decimal text.

        1 - alpha in floating point is not the decimal 1 - 0.99 (it is 0.010000000000000009);
        alpha is read as the decimal it prints as, so that 10 runs at alpha 0.9 have a tail of
        exactly one run.

        Example:
            >>> from assay.risk import CVaR
            >>> CVaR(0.99).level, 1 - 0.99
            (0.01, 0.010000000000000009)
        """
        return float(1 - Fraction(repr(self.alpha)))

    def tail_runs(self, n: int) -> float:
        """How many of `n` runs the tail averages: n (1 - alpha), fractional in general.

        Example:
            >>> from assay.risk import CVaR
            >>> CVaR(0.99).tail_runs(512), CVaR(0.9).tail_runs(10)
            (5.12, 1.0)
        """
        return float(n * (1 - Fraction(repr(self.alpha))))

    def __call__(self, values: Vector) -> Scalar:
        """The CVaR of `values`, shape (N,) with N (1 - alpha) >= 1."""
        n = values.shape[0]
        self.check_samples(n)
        if self.smooth is None:
            return _cvar_exact(values, self.tail_runs(n))
        return _cvar_smooth(values, self.level, self.smooth)

    def samples_needed(self) -> int:
        """The fewest runs whose tail holds at least one run: ceil(1 / (1 - alpha)).

        Example:
            >>> from assay.risk import CVaR
            >>> CVaR(0.99).samples_needed(), CVaR(0.98).samples_needed()
            (100, 50)
        """
        return math.ceil(1 / (1 - Fraction(repr(self.alpha))))

    def check_samples(self, n: int) -> None:
        """Raise a ValueError if the tail of `n` runs holds less than one run.

        Example:
            >>> from assay.risk import CVaR
            >>> CVaR(0.9).check_samples(10)
            >>> CVaR(0.9).check_samples(9)  # doctest: +ELLIPSIS
            Traceback (most recent call last):
                ...
            ValueError: cvar(0.9) of 9 samples: its tail holds 0.9 runs (n * (1 - alpha)), ...
        """
        if self.tail_runs(n) < 1.0:
            raise ValueError(
                f"{self} of {n} samples: its tail holds {format_number(self.tail_runs(n))} runs "
                f"(n * (1 - alpha)), less than one; it needs at least {self.samples_needed()} "
                "samples, and many more for a tail estimate that does not overfit the sample "
                "set (see docs/risk.md)"
            )

    def _key(self) -> tuple[int, bool, str, float, float]:
        smooth = -1.0 if self.smooth is None else self.smooth
        return (self._order, self.metric != "cost", self.metric, self.alpha, smooth)

    def __str__(self) -> str:
        arguments = [format_number(self.alpha)]
        if self.metric != "cost":
            arguments.append(self.metric)
        if self.smooth is not None:
            arguments.append(f"smooth={format_number(self.smooth)}")
        return f"cvar({', '.join(arguments)})"


def _cvar_exact(values: Vector, tail: float) -> Scalar:
    """(sum of the k largest + (tail - k) * the (k+1)-th largest) / tail, k = floor(tail)."""
    k = math.floor(tail)
    fraction = tail - k
    largest, _ = jax.lax.top_k(values, k + 1 if fraction > 0.0 else k)
    total = jnp.sum(largest[:k])
    if fraction > 0.0:
        total = total + fraction * largest[k]
    return total / tail


def _cvar_smooth(values: Vector, level: float, tau: float) -> Scalar:
    """min_t t + mean(tau * softplus((x - t) / tau)) / level, t by bisection, held fixed."""
    x = jax.lax.stop_gradient(values)
    # The derivative in t, 1 - mean(sigmoid((x - t) / tau)) / level, is increasing; it is
    # negative at min x - margin and positive at max x + margin.
    margin = tau * (abs(math.log((1.0 - level) / level)) + 1.0)

    def halve(_: int, bracket: tuple[Scalar, Scalar]) -> tuple[Scalar, Scalar]:
        low, high = bracket
        middle = 0.5 * (low + high)
        below = jnp.mean(jax.nn.sigmoid((x - middle) / tau)) > level
        return jnp.where(below, middle, low), jnp.where(below, high, middle)

    low, high = jax.lax.fori_loop(
        0, _BISECTION_STEPS, halve, (jnp.min(x) - margin, jnp.max(x) + margin)
    )
    t = 0.5 * (low + high)
    return t + jnp.mean(tau * jax.nn.softplus((values - t) / tau)) / level
