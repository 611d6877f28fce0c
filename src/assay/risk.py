"""Risk measures of a batch of simulated runs, composed as weighted sums of terms.

A design is scored on a sample set of N runs, each giving one value of every metric (the cost
among them). A risk measure maps those N values to one number to minimize. Three terms cover
what the optimizer needs:

- `Mean(metric)`: the sample mean.
- `Variance(metric)`: the unbiased sample variance, sum (x_i - mean)^2 / (N - 1), 0 for N = 1.
- `CVaR(alpha, metric, smooth=None)`: the conditional value at risk, the mean of the worst
  1 - alpha of the runs (Rockafellar-Uryasev), exact or, with `smooth=tau`, smooth.

A `Risk` is a weighted sum of terms with non-negative weights, built with `+` and scalar `*`
from `mean()`, `variance()` and `cvar(alpha)`:

    mean() + 0.1 * variance() + 2.0 * cvar(0.99, metric="max_estimation_error")

Risks are frozen dataclasses (hashable, compared by value, usable as static arguments of
`jax.jit`), kept in a canonical order, so that `mean() + variance() == variance() + mean()`;
`str(risk)` prints the text syntax that `parse_risk` reads back. `Risk.evaluate` is a JAX
function of the per-run values: it runs under `jax.jit` and `jax.grad`.

The text syntax (whitespace is free, names are identifiers):

    risk  := weighted ('+' weighted)*
    weighted := number '*' term | term ('*' number)?
    term  := 'mean' ('(' metric ')')? | 'variance' ('(' metric ')')?
           | 'cvar' '(' number (',' metric)? (',' 'smooth' '=' number)? ')'

A term without a metric is on the cost. The formulas, the smooth form's bound and the pitfall
of tail terms estimated from few runs are in docs/risk.md.
"""

from __future__ import annotations

import abc
import math
import numbers
import re
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, ClassVar

import jax
import jax.numpy as jnp

from assay._text import parse_error, real
from assay._types import Scalar, Vector

if TYPE_CHECKING:
    from assay.problem import DesignProblem

__all__ = [
    "DEFAULT",
    "CVaR",
    "Mean",
    "Risk",
    "Term",
    "Variance",
    "cvar",
    "from_variance_weight",
    "mean",
    "parse_risk",
    "variance",
]

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_BISECTION_STEPS = 100  # halves the bracket below float64 resolution even at range/tau = 2**45


def _format_number(value: float) -> str:
    """The shortest text that reads back as `value` (integers without a trailing '.0')."""
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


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


def _variance(values: Vector, mean: Scalar) -> Scalar:
    """The unbiased variance, written as `assay.problem.variance_regularized` writes it."""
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
        return _variance(values, jnp.mean(values))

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
        tail = self.tail_runs(n)
        if tail < 1.0:
            raise ValueError(f"{self} of {n} samples: {_too_few(self, n)}")
        if self.smooth is None:
            return _cvar_exact(values, tail)
        return _cvar_smooth(values, self.level, self.smooth)

    def samples_needed(self) -> int:
        """The fewest runs whose tail holds at least one run: ceil(1 / (1 - alpha)).

        Example:
            >>> from assay.risk import CVaR
            >>> CVaR(0.99).samples_needed(), CVaR(0.98).samples_needed()
            (100, 50)
        """
        return math.ceil(1 / (1 - Fraction(repr(self.alpha))))

    def _key(self) -> tuple[int, bool, str, float, float]:
        smooth = -1.0 if self.smooth is None else self.smooth
        return (self._order, self.metric != "cost", self.metric, self.alpha, smooth)

    def __str__(self) -> str:
        arguments = [_format_number(self.alpha)]
        if self.metric != "cost":
            arguments.append(self.metric)
        if self.smooth is not None:
            arguments.append(f"smooth={_format_number(self.smooth)}")
        return f"cvar({', '.join(arguments)})"


def _too_few(term: CVaR, n: int) -> str:
    return (
        f"its tail holds {_format_number(term.tail_runs(n))} runs (n * (1 - alpha)), less than "
        f"one; it needs at least {term.samples_needed()} samples, and many more for a tail "
        "estimate that does not overfit the sample set (see docs/risk.md)"
    )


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


def _weight(value: object) -> float:
    weight = real(value, "a risk's weight")
    if weight < 0.0:
        raise ValueError(
            f"a risk's weight must be >= 0, got {value!r}: a risk is a sum of penalties "
            "(write mean() + 0.1 * variance())"
        )
    return weight


@dataclass(frozen=True)
class Risk:
    """A risk measure: a weighted sum of terms, sum_j w_j * term_j, weights >= 0.

    Build it with `mean()`, `variance()`, `cvar(alpha)`, `+` and scalar `*` rather than by
    hand. Equal terms merge (their weights add); the terms are kept in a canonical order
    (means, variances, CVaRs; the cost first), so that two risks of the same terms and weights
    are equal. A zero weight keeps its term: it is evaluated and reported, and adds nothing
    (`from_variance_weight(0.0)` is `mean + 0*variance`).

    Args:
        terms: the (weight, term) pairs.

    Raises:
        ValueError: no terms, a weight that is negative or not a finite number, or an entry
            that is not a (weight, Term) pair.

    Example:
        >>> from assay.risk import Mean, Risk, Variance, mean, variance
        >>> risk = Risk(((0.1, Variance()), (1.0, Mean())))
        >>> risk == mean() + 0.1 * variance(), str(risk)
        (True, 'mean + 0.1*variance')
    """

    terms: tuple[tuple[float, Term], ...]
    __array_ufunc__ = None  # `np.float64(2) * risk` defers to Risk.__rmul__

    def __post_init__(self) -> None:
        if not isinstance(self.terms, tuple | list):
            raise ValueError(
                f"a risk's terms are a tuple of (weight, term) pairs, got {self.terms!r}; "
                "build risks with mean(), variance(), cvar(alpha), + and *"
            )
        merged: dict[Term, float] = {}
        for entry in self.terms:
            if not (isinstance(entry, tuple) and len(entry) == 2 and isinstance(entry[1], Term)):
                raise ValueError(
                    f"a risk's terms are (weight, term) pairs such as (0.1, Variance()), "
                    f"got {entry!r}"
                )
            weight, term = _weight(entry[0]), entry[1]
            merged[term] = _weight(merged[term] + weight) if term in merged else weight
        if not merged:
            raise ValueError("a risk needs at least one term: start from assay.risk.mean()")
        ordered = sorted(merged.items(), key=lambda item: item[0]._key())
        object.__setattr__(self, "terms", tuple((weight, term) for term, weight in ordered))

    # --- composition ---------------------------------------------------------------------

    def __add__(self, other: object) -> Risk:
        if not isinstance(other, Risk):
            raise ValueError(
                f"a risk can be added only to a risk (mean() + 0.1 * variance()), got "
                f"{other!r} ({type(other).__name__})"
            )
        return Risk(self.terms + other.terms)

    __radd__ = __add__

    def __sub__(self, other: object) -> Risk:
        raise ValueError(
            "a risk is a sum of terms with weights >= 0 and cannot be subtracted; to weigh a "
            "term less, give it a smaller weight (mean() + 0.1 * variance())"
        )

    def __mul__(self, other: object) -> Risk:
        if isinstance(other, bool) or not isinstance(other, numbers.Real):
            raise ValueError(
                f"a risk can be multiplied only by a number (0.1 * variance()), got {other!r} "
                f"({type(other).__name__})"
            )
        factor = _weight(other)
        return Risk(tuple((_weight(factor * weight), term) for weight, term in self.terms))

    __rmul__ = __mul__

    def __str__(self) -> str:
        return " + ".join(
            str(term) if weight == 1.0 else f"{_format_number(weight)}*{term}"
            for weight, term in self.terms
        )

    # --- what it needs -------------------------------------------------------------------

    @property
    def variance_weight(self) -> float | None:
        """w where this risk is `mean() + w * variance()` of the cost (what the optimizer's
        `variance_weight=w` means), else None.

        Example:
            >>> from assay.risk import DEFAULT, cvar
            >>> DEFAULT.variance_weight, (DEFAULT + cvar(0.9)).variance_weight
            (0.1, None)
        """
        weights = {term: weight for weight, term in self.terms}
        if set(weights) != {Mean(), Variance()} or weights[Mean()] != 1.0:
            return None
        return weights[Variance()]

    @property
    def has_tail(self) -> bool:
        """Whether the risk has a CVaR term (a tail that a sample set can overfit).

        Example:
            >>> from assay.risk import DEFAULT, cvar
            >>> DEFAULT.has_tail, (DEFAULT + cvar(0.9)).has_tail
            (False, True)
        """
        return any(isinstance(term, CVaR) for _, term in self.terms)

    @property
    def metrics(self) -> tuple[str, ...]:
        """The names of the metrics the risk reads, sorted.

        Example:
            >>> from assay.risk import cvar, mean
            >>> (mean() + cvar(0.99, metric="max_estimation_error")).metrics
            ('cost', 'max_estimation_error')
        """
        return tuple(sorted({term.metric for _, term in self.terms}))

    def check(self, problem: DesignProblem) -> None:
        """Raise a ValueError if the risk reads a metric that `problem` does not have.

        Example:
            >>> from assay.risk import cvar
            >>> cvar(0.99, metric="clearance").check(toy_problem)
            Traceback (most recent call last):
                ...
            ValueError: the risk 'cvar(0.99, clearance)' reads the metric 'clearance', which \
this problem does not have; its metrics are ['cost']
        """
        available = sorted(problem.metric_functions)
        for name in self.metrics:
            if name not in available:
                raise ValueError(
                    f"the risk {str(self)!r} reads the metric {name!r}, which this problem "
                    f"does not have; its metrics are {available}"
                )

    def tail_runs(self, n: int) -> dict[str, float]:
        """For each CVaR term (by its text), how many of `n` runs its tail averages.

        Example:
            >>> from assay.risk import cvar, mean
            >>> (mean() + cvar(0.99) + cvar(0.9, metric="error")).tail_runs(512)
            {'cvar(0.99)': 5.12, 'cvar(0.9, error)': 51.2}
        """
        return {str(term): term.tail_runs(n) for _, term in self.terms if isinstance(term, CVaR)}

    def check_samples(self, n: int) -> None:
        """Raise a ValueError if `n` runs cannot estimate a term: a CVaR term's tail holds
        less than one run, or a weighted variance has fewer than two runs.

        Example:
            >>> from assay.risk import cvar
            >>> cvar(0.99).check_samples(512)
            >>> cvar(0.99).check_samples(50)
            Traceback (most recent call last):
                ...
            ValueError: cvar(0.99) of 50 samples: its tail holds 0.5 runs (n * (1 - alpha)), \
less than one; it needs at least 100 samples, and many more for a tail estimate that does not \
overfit the sample set (see docs/risk.md)
        """
        for weight, term in self.terms:
            if isinstance(term, Variance) and weight > 0 and n < 2:
                raise ValueError(
                    f"the risk {str(self)!r} weighs a variance, which needs samples >= 2 to "
                    f"estimate, got samples={n}"
                )
        self._check_tails(n)

    def _check_tails(self, n: int) -> None:
        for _, term in self.terms:
            if isinstance(term, CVaR) and term.tail_runs(n) < 1.0:
                raise ValueError(f"{term} of {n} samples: {_too_few(term, n)}")

    # --- value ---------------------------------------------------------------------------

    def evaluate(self, values: Mapping[str, Vector]) -> tuple[Scalar, dict[str, Scalar]]:
        """The risk of a batch of runs: `(total, {term text: unweighted term value})`.

        A JAX function of the values: it runs under `jax.jit` and `jax.grad`. The total is
        summed term by term in the canonical order, each weight times its term; for
        `mean() + w * variance()` of the cost it equals `variance_regularized(costs, w)[0]`
        to the bit, gradient included.

        Args:
            values: each metric the risk reads (`metrics`), by name, to a vector of its
                per-run values, shape (N,), the same N for all; other names are ignored.

        Raises:
            ValueError: a metric is missing, or its values are not a vector of the common
                length N, or a CVaR term's tail holds less than one run.

        Example:
            >>> from assay.risk import cvar, mean, variance
            >>> risk = mean() + 0.5 * variance() + 2.0 * cvar(0.5, metric="error")
            >>> total, terms = risk.evaluate(
            ...     {"cost": jnp.array([1.0, 3.0]), "error": jnp.array([0.1, 0.4])}
            ... )
            >>> round(float(total), 12), {text: float(value) for text, value in terms.items()}
            (3.8, {'mean': 2.0, 'variance': 2.0, 'cvar(0.5, error)': 0.4})
        """
        vectors: dict[str, Vector] = {}
        for name in self.metrics:
            if name not in values:
                raise ValueError(
                    f"the risk {str(self)!r} reads the metric {name!r}; values has {sorted(values)}"
                )
            vector = jnp.asarray(values[name])
            if vector.ndim != 1:
                raise ValueError(
                    f"a risk needs one number per run: the values of {name!r} must have shape "
                    f"(N,), got shape {vector.shape}; a risk on a metric that is not a scalar "
                    "is not defined"
                )
            vectors[name] = vector
        lengths = {name: vector.shape[0] for name, vector in vectors.items()}
        if len(set(lengths.values())) > 1:
            raise ValueError(f"the metrics must have one value per run each, got lengths {lengths}")
        self._check_tails(next(iter(lengths.values())))
        means = {name: jnp.mean(vector) for name, vector in vectors.items()}
        parts: dict[str, Scalar] = {}
        total: Scalar | None = None
        for weight, term in self.terms:
            vector = vectors[term.metric]
            if isinstance(term, Mean):
                value = means[term.metric]
            elif isinstance(term, Variance):
                value = _variance(vector, means[term.metric])
            else:
                value = term(vector)
            parts[str(term)] = value
            total = weight * value if total is None else total + weight * value
        assert total is not None  # a risk has at least one term
        return total, parts

    # --- tables --------------------------------------------------------------------------

    @classmethod
    def from_table(cls, table: Mapping[str, object]) -> Risk:
        """The risk of a `[risk]` table of a run.toml: each key a term, each value its weight.

        Example:
            >>> from assay.risk import Risk
            >>> table = {"mean": 1.0, "variance": 0.1, "cvar(0.99, max_estimation_error)": 2}
            >>> print(Risk.from_table(table))
            mean + 0.1*variance + 2*cvar(0.99, max_estimation_error)
            >>> Risk.from_table({"cvar(0.99)": -1.0})
            Traceback (most recent call last):
                ...
            ValueError: [risk] 'cvar(0.99)': a risk's weight must be >= 0, got -1.0: a risk \
is a sum of penalties (write mean() + 0.1 * variance())
        """
        if not isinstance(table, Mapping) or not table:
            raise ValueError(
                f"a [risk] table maps terms to weights, such as {{mean = 1.0, variance = 0.1}}, "
                f"got {table!r}"
            )
        pairs: list[tuple[float, Term]] = []
        seen: dict[Term, str] = {}
        for key, weight in table.items():
            if not isinstance(key, str):
                raise ValueError(f"[risk] keys are terms such as 'mean', got {key!r}")
            try:
                term = _Parser(key).only_term()
                pairs.append((_weight(weight), term))
            except ValueError as error:
                raise ValueError(f"[risk] {key!r}: {error}") from None
            if term in seen:
                raise ValueError(
                    f"[risk] {seen[term]!r} and {key!r} are the same term {str(term)!r}; "
                    "give it once"
                )
            seen[term] = key
        return cls(tuple(pairs))

    def to_table(self) -> dict[str, float]:
        """The `[risk]` table of this risk, which `Risk.from_table` reads back.

        Example:
            >>> from assay.risk import DEFAULT
            >>> DEFAULT.to_table()
            {'mean': 1.0, 'variance': 0.1}
        """
        return {str(term): weight for weight, term in self.terms}


def mean(metric: str = "cost") -> Risk:
    """The mean of a metric, as a risk of one term with weight 1.

    Example:
        >>> from assay.risk import mean
        >>> print(mean(), mean("error"), 2 * mean())
        mean mean(error) 2*mean
    """
    return Risk(((1.0, Mean(metric)),))


def variance(metric: str = "cost") -> Risk:
    """The unbiased variance of a metric, as a risk of one term with weight 1.

    Example:
        >>> from assay.risk import mean, variance
        >>> print(mean() + 0.1 * variance())
        mean + 0.1*variance
    """
    return Risk(((1.0, Variance(metric)),))


def cvar(alpha: float, metric: str = "cost", smooth: float | None = None) -> Risk:
    """The CVaR of a metric at level `alpha` (see `CVaR`), as a risk of one term, weight 1.

    Example:
        >>> from assay.risk import cvar
        >>> print(cvar(0.99, metric="max_estimation_error"), cvar(0.9, smooth=0.01))
        cvar(0.99, max_estimation_error) cvar(0.9, smooth=0.01)
    """
    return Risk(((1.0, CVaR(alpha, metric, smooth)),))


def from_variance_weight(weight: float) -> Risk:
    """The risk that `variance_weight=weight` means: `mean() + weight * variance()`.

    Example:
        >>> from assay.risk import DEFAULT, from_variance_weight
        >>> from_variance_weight(0.1) == DEFAULT, str(from_variance_weight(0))
        (True, 'mean + 0*variance')
    """
    return mean() + weight * variance()


DEFAULT = mean() + 0.1 * variance()
"""The default risk, the paper's objective (eq. 2): mean + 0.1 * variance of the cost."""


# --- the text syntax ---------------------------------------------------------------------

_TOKEN = re.compile(
    r"""
    (?P<space>\s+)
  | (?P<number>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)
  | (?P<name>[A-Za-z_][A-Za-z0-9_]*)
  | (?P<symbol>[-+*(),=/])
    """,
    re.VERBOSE,
)
_TERMS = "a term (mean, variance or cvar(alpha))"


@dataclass(frozen=True)
class _Token:
    kind: str  # "number", "name", "symbol", "other" (a character of no token) or "end"
    text: str
    offset: int

    def describe(self) -> str:
        if self.kind == "end":
            return "end of text"
        if self.kind in ("number", "name"):
            return f"the {self.kind} {self.text!r}"
        return repr(self.text)


def _tokens(text: str) -> list[_Token]:
    tokens: list[_Token] = []
    offset = 0
    while offset < len(text):
        found = _TOKEN.match(text, offset)
        if found is None:
            tokens.append(_Token("other", text[offset], offset))
            offset += 1
            continue
        if found.lastgroup != "space":
            assert found.lastgroup is not None
            tokens.append(_Token(found.lastgroup, found.group(), offset))
        offset = found.end()
    tokens.append(_Token("end", "", len(text)))
    return tokens


class _Parser:
    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens = _tokens(text)
        self.index = 0

    @property
    def token(self) -> _Token:
        return self.tokens[self.index]

    def fail(self, expected: str, token: _Token | None = None) -> ValueError:
        token = self.token if token is None else token
        return parse_error(self.text, token.offset, expected, token.describe())

    def accept(self, symbol: str) -> bool:
        if self.token.kind == "symbol" and self.token.text == symbol:
            self.index += 1
            return True
        return False

    def expect(self, symbol: str, expected: str | None = None) -> None:
        if not self.accept(symbol):
            raise self.fail(expected or repr(symbol))

    def take(self, kind: str, expected: str) -> _Token:
        token = self.token
        if token.kind != kind:
            raise self.fail(expected)
        self.index += 1
        return token

    def number(self, expected: str) -> tuple[float, _Token]:
        token = self.take("number", expected)
        return float(token.text), token

    def risk(self) -> Risk:
        pairs = [self.weighted()]
        while self.accept("+"):
            pairs.append(self.weighted())
        if self.token.kind != "end":
            raise self.fail("'+' or end of text")
        return Risk(tuple(pairs))

    def only_term(self) -> Term:
        term = self.term()
        if self.token.kind != "end":
            raise self.fail("end of text (a key is one term; its weight is the value)")
        return term

    def weighted(self) -> tuple[float, Term]:
        if self.token.kind == "number":
            weight = self.weight()
            self.expect("*", "'*' after a weight (0.1*variance)")
            return weight, self.term()
        term = self.term()
        if self.accept("*"):
            return self.weight(), term
        if self.token.kind != "end" and self.token.text != "+":
            raise self.fail("'*', '+' or end of text")
        return 1.0, term

    def weight(self) -> float:
        value, token = self.number("a weight (a number >= 0)")
        if not math.isfinite(value):
            raise self.fail("a finite weight", token)
        return value

    def term(self) -> Term:
        token = self.token
        if token.kind != "name" or token.text not in ("mean", "variance", "cvar"):
            raise self.fail(_TERMS)
        self.index += 1
        if token.text == "cvar":
            return self.cvar()
        metric = "cost"
        if self.accept("("):
            metric = self.take("name", "a metric name").text
            self.expect(")")
        return Mean(metric) if token.text == "mean" else Variance(metric)

    def cvar(self) -> CVaR:
        self.expect("(", "'(' (cvar takes its level: cvar(0.99))")
        alpha, alpha_token = self.number("alpha, a number in (0, 1)")
        if not 0.0 < alpha < 1.0:
            raise self.fail("alpha, a number in (0, 1)", alpha_token)
        metric, smooth = "cost", None
        if self.accept(","):
            name = self.take("name", "a metric name or smooth=tau")
            if name.text == "smooth" and self.accept("="):
                smooth = self.temperature()
            else:
                metric = name.text
                if self.accept(","):
                    keyword = self.take("name", "smooth=tau")
                    if keyword.text != "smooth":
                        raise self.fail("smooth=tau", keyword)
                    self.expect("=")
                    smooth = self.temperature()
        self.expect(")", "',' or ')'" if smooth is None else "')'")
        return CVaR(alpha, metric, smooth)

    def temperature(self) -> float:
        tau, token = self.number("a temperature (a number > 0)")
        if not 0.0 < tau < math.inf:
            raise self.fail("a temperature (a finite number > 0)", token)
        return tau


def parse_risk(text: str) -> Risk:
    """Read a risk from its text, as `--risk` gives it; `parse_risk(str(risk)) == risk`.

    A sum (`+`) of terms, each `number*term` or `term*number` or a bare term (weight 1):
    `mean` and `variance` with an optional `(metric)`, `cvar(alpha[, metric][, smooth=tau])`.
    Whitespace is free; a term without a metric is on the cost.

    Raises:
        ValueError: the text is not a risk; the message gives the column, what was expected
            there, and the text with a caret under the column.

    Example:
        >>> from assay.risk import cvar, mean, parse_risk, variance
        >>> parse_risk("mean + 0.1*variance + 2*cvar(0.99, max_estimation_error)") == (
        ...     mean() + 0.1 * variance() + 2.0 * cvar(0.99, metric="max_estimation_error")
        ... )
        True
        >>> parse_risk("mean + 0.1 variance")
        Traceback (most recent call last):
            ...
        ValueError: expected '*' after a weight (0.1*variance) at column 12, found the name \
'variance':
            mean + 0.1 variance
                       ^
    """
    if not isinstance(text, str):
        raise ValueError(f"a risk's text must be a string, got {type(text).__name__}")
    return _Parser(text).risk()
