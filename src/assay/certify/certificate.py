"""Certificates: a GEV fit of block maxima turned into a bound a robotics engineer can read.

`certify` (the paper's Algorithm 1) bounds a metric's worst case; `sensitivity` (Algorithm 2)
bounds the slope |J(φ1) - J(φ2)| / ||φ1 - φ2|| over the varied exogenous names. Both sample
`blocks + holdout` blocks with `fold_in(key, b)`: blocks `0 .. blocks-1` are fitted and blocks
`blocks .. blocks+holdout-1` are held out for the KS soundness tests, so the test data are never
the fitting data.

Failed simulations (a NaN or inf metric) are refused by default (`nonfinite="error"`). With
`nonfinite="inf"` they count as `+inf`: the blocks that hold them have an infinite maximum, no GEV
is fitted (a GEV has no mass at infinity), every bound is `inf` and the statement says that no
finite bound is certified. Failures are never dropped.

The work after sampling is `assay.certify.from_maxima`; the value returned is
`assay.certify.result.Certificate`, re-exported here with `Exceedances` and `RULES`.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal, Unpack

from assay._types import Design, Key
from assay.certify.fit_methods import FitMethod, choose_fit_method
from assay.certify.from_maxima import certificate_from_maxima
from assay.certify.result import Certificate, Exceedances
from assay.certify.rules import RULES
from assay.certify.sampling import (
    BlockMaxima,
    SamplingOptions,
    block_maxima,
    check_options,
    slope_maxima,
)
from assay.certify.statement import _number as _number
from assay.problem import DesignProblem, check_key

__all__ = ["RULES", "Certificate", "CertifyOptions", "Exceedances", "certify", "sensitivity"]


class CertifyOptions(SamplingOptions, total=False):
    """The keyword arguments `certify` and `sensitivity` share, each optional (`certify` says
    what each does and its default): what is certified and how, and how the blocks run.

    Example:
        >>> options: CertifyOptions = {"blocks": 100, "holdout": 0, "precision": "double"}
        >>> sorted(options)
        ['blocks', 'holdout', 'precision']
    """

    metric: str
    blocks: int
    block_size: int
    holdout: int
    method: FitMethod | Literal["mle", "bayes"]
    content: float
    confidence: float
    fit_key: Key | None
    fit_options: Mapping[str, Any] | None
    threshold: float | None


def _check_level(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 < value < 1.0:
        raise ValueError(f"{name} must be a number in (0, 1), e.g. 0.97, got {value!r}")
    return float(value)


def _check_threshold(threshold: Any) -> float | None:
    if threshold is None:
        return None
    if isinstance(threshold, bool) or not isinstance(threshold, int | float):
        raise ValueError(f"threshold must be a number or None, got {threshold!r}")
    if not math.isfinite(threshold):
        raise ValueError(f"threshold must be finite, got {threshold!r}")
    return float(threshold)


def _check_common(
    blocks: Any,
    holdout: Any,
    method: Any,
    fit_options: Mapping[str, Any] | None,
    content: Any,
    confidence: Any,
    executor: Any,
) -> tuple[FitMethod, float, float]:
    if executor is not None and not callable(getattr(executor, "map", None)):
        raise ValueError(
            f"executor={executor!r} is not supported yet as a value: pass None, "
            "assay.executors.LocalExecutor() or assay.executors.RayExecutor(address=...)"
        )
    if isinstance(blocks, bool) or int(blocks) != blocks or blocks < 10:
        raise ValueError(f"blocks must be an integer >= 10 to fit a GEV, got {blocks!r}")
    if isinstance(holdout, bool) or int(holdout) != holdout or not (holdout == 0 or holdout >= 5):
        raise ValueError(f"holdout must be 0 (no KS tests) or an integer >= 5, got {holdout!r}")
    chosen = choose_fit_method(method, **dict(fit_options or {}))
    return chosen, _check_level("content", content), _check_level("confidence", confidence)


def _certified(
    sampler: Callable[..., BlockMaxima],
    problem: DesignProblem,
    design: Design,
    *,
    key: Key,
    metric: str = "cost",
    blocks: int = 1000,
    block_size: int = 1000,
    holdout: int = 200,
    method: FitMethod | Literal["mle", "bayes"] = "mle",
    content: float = 0.97,
    confidence: float = 0.97,
    fit_key: Key | None = None,
    fit_options: Mapping[str, Any] | None = None,
    threshold: float | None = None,
    **sampling: Unpack[SamplingOptions],
) -> Certificate:
    """Algorithms 1 and 2 alike: the arguments checked before any work, `blocks + holdout`
    blocks from `sampler` (`block_maxima` or `slope_maxima`), then their certificate."""
    began = time.perf_counter()
    chosen, content, confidence = _check_common(
        blocks, holdout, method, fit_options, content, confidence, sampling.get("executor")
    )
    key = check_key(key)
    sample = sampler(
        problem,
        design,
        key=key,
        metric=metric,
        # A certificate's blocks start at block 0 (its provenance's `fit_blocks`).
        start=0,
        blocks=int(blocks) + int(holdout),
        block_size=block_size,
        **sampling,
    )
    return certificate_from_maxima(
        sample,
        key=key,
        blocks=int(blocks),
        holdout=int(holdout),
        method=chosen,
        content=content,
        confidence=confidence,
        fit_key=fit_key,
        threshold=_check_threshold(threshold),
        began=began,
    )


def certify(
    problem: DesignProblem,
    design: Design,
    *,
    key: Key,
    **options: Unpack[CertifyOptions],
) -> Certificate:
    """Certify the worst case of a metric of a design (the paper's Algorithm 1).

    Samples `blocks + holdout` block maxima (`block_maxima`, block `b` from `fold_in(key, b)`),
    fits a GEV to the first `blocks`, bounds them by every rule in `RULES` (the `guarded` one
    is stated), estimates P(ξ<0), bounds the end point when the tail is credibly bounded
    (P(ξ<0) >= `confidence`), and tests the fit on the `holdout` later blocks (one-sided KS).

    Every argument after `key` is optional (`CertifyOptions`); where no default is said, it is
    `None`.

    Args:
        problem: the design problem.
        design: the design to certify.
        key: a JAX key; block `b` uses `fold_in(key, b)`.
        metric: `"cost"` (the default) or a name in `problem.metrics`.
        blocks: fitted blocks (at least 10; default 1000).
        block_size: simulations per block (default 1000).
        holdout: further blocks for the KS soundness tests (0 skips them; default 200).
        method: how the GEV is fitted: `MLE()` or `Bayes(chains=..., warmup=..., draws=...)`
            (NumPyro NUTS), or its name, `"mle"` (the default) or `"bayes"` (that method with
            its defaults).
        content: the fraction of blocks whose maximum the bound covers (default 0.97).
        confidence: the confidence of the bound, and the KS tests' level (default 0.97).
        nonfinite: `"error"` (the default) refuses failed simulations with a `ValueError`;
            `"inf"` counts them as `+inf` and the certificate then states that no finite
            bound holds.
        store: where block maxima are saved and resumed from (see `block_maxima`).
        progress: `progress(done_simulations, total_simulations)` after each chunk.
        fit_key: key of a fit that needs one (Bayes); default `fold_in(key, 2**32 - 1)`.
        fit_options: options of the method named by `method` (`{"chains": 2}` with `"bayes"`
            is `Bayes(chains=2)`); none beside a method value, which holds its own.
        chunk_blocks: blocks per jitted call (`None` chooses; the numbers do not depend on it).
        executor: where the blocks run: `None` (this process), an
            `assay.executors.LocalExecutor` or a `RayExecutor`; the certificate is the same
            to the bit on the same platform (block `b` always uses `fold_in(key, b)`).
        problem_spec: `(spec, options)` for `assay.cases.load_problem` that loads `problem`
            (a case name or `"path/file.py:factory"`); a `RayExecutor`'s workers need it.
        precision: `"double"` (the default) or `"single"` (simulate in float32: faster, for a
            simulator that computes in its inputs' precision; see `block_maxima`). `"double"` needs
            JAX's 64-bit mode (`assay.enable_double_precision()`) and a float64 design, and
            is refused otherwise. Recorded in the certificate's provenance.
        threshold: count the runs above this value among all simulations, with a
            Clopper-Pearson interval (`Certificate.exceedances`); `None` counts those above
            the stated bound.

    Returns:
        The `Certificate`.

    Example:
        >>> import jax, jax.numpy as jnp, numpyro.distributions as dist
        >>> problem = DesignProblem(
        ...     jnp.array([1.0]),
        ...     exogenous={"a": dist.Normal(0.0, 1.0), "b": dist.Uniform(0.0, 1.0)},
        ...     simulate=lambda theta, phi: theta[0] * phi["a"] + phi["b"],
        ...     cost=lambda trace: trace,
        ... )
        >>> certificate = certify(
        ...     problem, jnp.array([1.0]), key=jax.random.key(0), blocks=100, block_size=100,
        ...     holdout=50,
        ... )
        >>> certificate.statement.startswith("With 97% confidence")
        True
    """
    check_options("certify", options, CertifyOptions)
    return _certified(block_maxima, problem, design, key=key, **options)


def sensitivity(
    problem: DesignProblem,
    design: Design,
    *,
    key: Key,
    vary: Sequence[str] | None = None,
    nominal: Mapping[str, Any] | None = None,
    **options: Unpack[CertifyOptions],
) -> Certificate:
    """Certify the sensitivity of a metric to some exogenous names (the paper's Algorithm 2).

    As `certify`, on the maxima of slopes |J(φ1) - J(φ2)| / ||φ1 - φ2|| (`slope_maxima`): the
    norm runs over the `vary` names only, the others are frozen at `nominal`. A credibly bounded
    tail (ξ<0) is evidence, under the GEV model, that J∘S is Lipschitz in those names; the
    fitted end point is the model's extrapolation of the constant, not a proof of it.

    Args:
        problem, design, key, metric, blocks, block_size, holdout, method, content,
            confidence, nonfinite, store, progress, fit_key, fit_options, chunk_blocks,
            executor, problem_spec, precision, threshold: as in `certify` (`block_size`
            counts pairs, two simulations each; `problem_spec` names the problem before
            `nominal` freezes).
        vary: the exogenous names that vary; `None` means every name the problem does not freeze.
        nominal: values for each name that is neither varied nor frozen in `problem`.

    Returns:
        The `Certificate`, with `kind="sensitivity"`.

    Example:
        >>> certificate = sensitivity(
        ...     toy_problem, jnp.array([1.0]), key=jax.random.key(0), vary=["a"],
        ...     nominal={"b": 0.5}, blocks=20, block_size=10, holdout=0,
        ... )
        >>> certificate.kind
        'sensitivity'
    """
    check_options("sensitivity", options, CertifyOptions)
    sampler = functools.partial(slope_maxima, vary=vary, nominal=nominal)
    return _certified(sampler, problem, design, key=key, **options)
