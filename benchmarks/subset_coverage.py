"""How often a method's 95% interval holds the truth, on problems known in closed form.

Each row runs `assay.failure_probability(..., method="subset")` with keys 0..R-1 on a problem
whose failure probability has a closed form, and prints the fraction of intervals that hold the
truth, the mean estimate over the truth, the estimates' spread (standard deviation over mean)
beside the mean stated coefficient of variation, and the chains' mean acceptance rate.
docs/failure.md quotes the table.

Run: `python -m benchmarks.subset_coverage` (about a minute on 2 cores). With the argument
`is`, the same problems go to importance sampling (`method="is"`) with 20,000 runs each (the
fitting's included) and keys 0..99, and the acceptance column is the mean number of
cross-entropy levels instead (about two minutes).
"""

import math
import sys

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import scipy.stats

import assay


def _sum_problem(names: dict[str, dist.Distribution]) -> assay.DesignProblem:
    scale = 1.0 / math.sqrt(len(names)) if len(names) > 2 else 1.0
    return assay.DesignProblem(
        jnp.array([0.0]),
        exogenous=names,
        simulate=lambda theta, phi: scale * sum(phi[name] for name in names) + theta[0],
        cost=lambda trace: trace,
        upper=jnp.array([1.0]),
    )


def _normal_sum_tail(threshold: float) -> float:
    """P(a + u > threshold) for a standard normal a and u uniform on (0, 1)."""

    def antiderivative(s: float) -> float:
        return s * scipy.stats.norm.sf(s) - scipy.stats.norm.pdf(s)

    return float(antiderivative(threshold) - antiderivative(threshold - 1.0))


def _rows() -> list[tuple[str, assay.DesignProblem, float, float, int, int]]:
    normal = dist.Normal(0.0, 1.0)
    two = _sum_problem({"a": normal, "b": normal})
    ten = _sum_problem({f"x{i}": normal for i in range(10)})
    bounded = _sum_problem({"a": normal, "u": dist.Uniform(0.0, 1.0)})
    sqrt2 = math.sqrt(2.0)
    return [
        ("a + b, two standard normals", two, sqrt2 * scipy.stats.norm.isf(1e-5), 1e-5, 1000, 400),
        ("a + b, two standard normals", two, sqrt2 * scipy.stats.norm.isf(1e-6), 1e-6, 2000, 200),
        ("a + u, u uniform on (0, 1)", bounded, 4.0, _normal_sum_tail(4.0), 1000, 400),
        ("sum of 10 standard normals / sqrt(10)", ten, scipy.stats.norm.isf(1e-5), 1e-5, 1000, 400),
    ]


def main(method: str = "subset") -> None:
    assay.enable_double_precision()
    print(
        f"| problem | p | {'runs' if method == 'is' else 'samples per level'} | keys | 95% "
        "intervals holding the truth | mean estimate / p | spread of the estimates | mean "
        f"stated CoV | {'mean levels' if method == 'is' else 'mean acceptance'} |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for label, problem, threshold, truth, size, keys in _rows():
        if method == "is":
            size, keys = 20_000, 100
        results = [
            assay.failure_probability(
                problem,
                problem.design,
                key=jax.random.key(seed),
                metric="cost",
                threshold=float(threshold),
                method=method,
                simulations=size,
            )
            for seed in range(keys)
        ]
        estimates = np.array([r.estimate for r in results])
        held = np.mean([r.lower <= truth <= r.upper for r in results])
        stated = np.mean([r.coefficient_of_variation for r in results])
        spread = estimates.std() / estimates.mean()
        digits = 3 if method == "is" else 2
        if method == "is":
            last = f"{np.mean([len(r.levels) for r in results]):.1f}"
        else:
            last = f"{np.mean([rate for r in results for rate in r.acceptance]):.2f}"
        print(
            f"| {label} | {truth:.2g} | {size:,} | {keys} | {held:.3f} | "
            f"{estimates.mean() / truth:.2f} | {spread:.{digits}f} | {stated:.{digits}f} | "
            f"{last} |",
            flush=True,
        )


if __name__ == "__main__":
    main(*sys.argv[1:2])
