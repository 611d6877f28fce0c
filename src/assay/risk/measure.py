"""A risk measure, `Risk`: a weighted sum of terms, and the functions that build one.

`mean()`, `variance()` and `cvar(alpha)` are risks of one term; `+` and scalar `*` combine
them; `parse_risk` reads the text that `str(risk)` writes.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import jax.numpy as jnp

from assay._text import format_number, real
from assay._types import Scalar, Vector
from assay.risk import _syntax
from assay.risk.terms import CVaR, Mean, Term, Variance, unbiased_variance

if TYPE_CHECKING:
    from assay.problem import DesignProblem

__all__ = [
    "DEFAULT",
    "Risk",
    "cvar",
    "from_variance_weight",
    "mean",
    "parse_risk",
    "variance",
]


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
            str(term) if weight == 1.0 else f"{format_number(weight)}*{term}"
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
            if isinstance(term, CVaR):
                term.check_samples(n)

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
                value = unbiased_variance(vector, means[term.metric])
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
                term = _syntax.term(key)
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
    return Risk(_syntax.weighted_terms(text))
