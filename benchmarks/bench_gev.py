"""Timings of GEV fitting and the coverage study (after a warm-up call of each)."""

import time

import jax
import numpy as np

from assay.certify.coverage import coverage_study
from assay.certify.gev import fit_gev
from assay.certify.gev_distribution import gev_sample


def _maxima(seed: int) -> np.ndarray:
    with jax.enable_x64(True):
        return np.asarray(
            jax.block_until_ready(gev_sample(jax.random.key(seed), 0.17, 0.0085, 0.02, (1000,)))
        )


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def rows() -> list[tuple[str, float, str]]:
    """Figures: MLE fit, NUTS fit, MLE coverage study (seconds)."""
    x, y = _maxima(0), _maxima(1)
    fit_gev(x)  # warm-up: compiles the likelihood
    mle = _timed(lambda: fit_gev(y))
    fit_gev(x, "bayes", key=jax.random.key(0), warmup=10, draws=10)
    nuts = _timed(lambda: fit_gev(y, "bayes", key=jax.random.key(1)))
    coverage_study("gev0.2", key=jax.random.key(0), repetitions=2)
    cov = _timed(lambda: coverage_study("gev0.2", key=jax.random.key(1), repetitions=100))
    return [
        ("MLE fit of 1,000 maxima", mle, "s"),
        ("NUTS 4 chains x 2,000 draws on 1,000 maxima", nuts, "s"),
        ("coverage study, 100 repetitions, MLE", cov, "s"),
    ]


if __name__ == "__main__":
    for name, value, unit in rows():
        print(f"{name:50s} {value:10.3f} {unit}")
