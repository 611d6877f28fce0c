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

from assay.risk.measure import (
    DEFAULT,
    Risk,
    cvar,
    from_variance_weight,
    mean,
    parse_risk,
    variance,
)
from assay.risk.terms import CVaR, Mean, Term, Variance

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
