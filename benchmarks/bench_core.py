"""The objective's value and gradient on the built-in toy problem at N = 512."""

import jax

from assay.cases import load_problem
from assay.objective import make_value_and_grad
from assay.risk import DEFAULT
from benchmarks._timing import best_of, seconds


def rows() -> list[tuple[str, float, str]]:
    problem = load_problem("toy")
    phis = problem.sample_exogenous(jax.random.key(0), 512)
    flat = problem.flatten(problem.design)
    ad = jax.jit(make_value_and_grad(problem, DEFAULT, "ad"))
    fd = jax.jit(make_value_and_grad(problem, DEFAULT, "fd"))
    compile_time = seconds(lambda: ad.lower(flat, phis).compile())
    ad_time = best_of(lambda: ad(flat, phis))
    fd_time = best_of(lambda: fd(flat, phis))
    return [
        ("toy: value and gradient (AD), N=512", ad_time * 1e3, "ms"),
        ("toy: value and gradient (FD), N=512", fd_time * 1e3, "ms"),
        ("toy: FD / AD time", fd_time / ad_time, "ratio"),
        ("toy: compile value and gradient", compile_time, "s"),
    ]
