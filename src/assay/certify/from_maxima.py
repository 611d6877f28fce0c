"""From sampled block maxima to a `Certificate`: the GEV fit, every rule's bound, the fit's checks,
the KS soundness tests, the runs above a threshold, the statement and the provenance.

`certify` and `sensitivity` (`assay.certify.certificate`) sample the maxima and hand them here;
what follows is the same for both algorithms.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import jax
import numpy as np

from assay._provenance import now, versions
from assay._types import Key
from assay.certify.fit_methods import MLE, FitMethod
from assay.certify.gev import GEVFit, fit_gev
from assay.certify.maxima import BlockMaxima
from assay.certify.result import Certificate, Exceedances
from assay.certify.rules import RULES, StatedBound, constant_bound, guarded_bounds
from assay.certify.soundness import Soundness, ks_soundness
from assay.certify.statement import statement

__all__ = ["certificate_from_maxima"]

_FIT_STREAM = 2**32 - 1
"""`fold_in(key, _FIT_STREAM)` is the Bayesian fit's key when no `fit_key` is given; block
indices stay below 2**31, so it never equals a block's key."""

_KS_ALPHA = 0.05
_DIAGNOSTICS_STREAM = 2**32 - 2
"""`fold_in(key, _DIAGNOSTICS_STREAM)` draws the diagnostics' simulations (no block's key)."""


def _fit_checks(
    sample: BlockMaxima,
    fit: GEVFit,
    holdout_maxima: np.ndarray,
    *,
    key: jax.Array,
    blocks: int,
    content: float,
    confidence: float,
) -> tuple[dict[str, Any], dict[str, float | None], list[str]]:
    """The fit's diagnostics (JSON data), the threshold model's bound, and warnings to state.

    The GEV diagnostics and the Anderson-Darling test use a maximum-likelihood fit (refitted
    when the certificate's fit is Bayesian); the threshold model fits the fitted blocks' kept
    values (`BlockMaxima.top`), the same simulations as the block maxima.
    """
    from assay.certify.diagnostics import anderson_darling, block_size_stability, gev_diagnostics
    from assay.certify.pot import fit_pot

    mle = fit if fit.method == MLE.name else fit_gev(fit.data, MLE())
    stream = jax.random.fold_in(key, _DIAGNOSTICS_STREAM)
    checks: dict[str, Any] = {}
    warnings: list[str] = []
    try:
        diagnostics = gev_diagnostics(
            mle, key=jax.random.fold_in(stream, 0), content=content, confidence=confidence
        )
        checks["gev"] = diagnostics.to_dict()
        warnings += diagnostics.warnings
    except ValueError as error:
        checks["gev"] = {"error": str(error)}
    if holdout_maxima.size:
        test = anderson_darling(mle, holdout_maxima, key=jax.random.fold_in(stream, 1))
        checks["anderson_darling"] = test.to_dict()
        if test.rejected:
            warnings.append(
                f"WARNING: an Anderson-Darling test on {holdout_maxima.size:,} held-out blocks "
                "rejects the fitted GEV (it weighs the tail the bound lives in)"
            )
    if blocks >= 20:
        stability = block_size_stability(fit.data, content=content, confidence=confidence)
        checks["block_size_stability"] = stability.to_dict()
        warnings += [f"WARNING: {warning}" for warning in stability.warnings]
    pot_bound: float | None = None
    try:
        pot = fit_pot(sample.top[:blocks], block_size=sample.block_size, confidence=confidence)
        result = pot.bound(content, confidence)
        checks["pot"] = {"fit": pot.to_dict(), "bound": result.to_dict()}
        pot_bound = result.value if result.regular else None
    except ValueError as error:
        checks["pot"] = {"error": str(error)}
    return checks, {"pot": pot_bound}, warnings


def certificate_from_maxima(
    sample: BlockMaxima,
    *,
    key: jax.Array,
    blocks: int,
    holdout: int,
    method: FitMethod,
    content: float,
    confidence: float,
    fit_key: Key | None,
    threshold: float | None,
    began: float,
) -> Certificate:
    """The certificate of sampled block maxima: what `certify` and `sensitivity` return.

    The first `blocks` maxima are fitted and bounded by every rule in `RULES`, the fit is
    checked (`_fit_checks`) and tested on the `holdout` later ones (one-sided KS), the runs above
    `threshold` (the stated bound when `None`) are counted, and the statement and provenance
    are written. The arguments are as `certify` has checked them.

    Args:
        sample: `blocks + holdout` block maxima, from `block_maxima` or `slope_maxima`.
        key: the key they were sampled with (the fit's and the checks' keys derive from it).
        blocks: the fitted blocks.
        holdout: the held-out blocks, after them.
        method: how the GEV is fitted.
        content: the fraction of blocks the bound covers.
        confidence: the confidence of the bound, and the KS tests' level.
        fit_key: the key of a fit that needs one; `None` derives one from `key`.
        threshold: count the runs above this value; `None` counts those above the bound.
        began: the `time.perf_counter()` at which the certification began.

    Returns:
        The `Certificate`.

    Example:
        >>> import time
        >>> from assay.certify.fit_methods import MLE
        >>> from assay.certify.sampling import block_maxima
        >>> key = jax.random.key(0)
        >>> sample = block_maxima(
        ...     toy_problem, jnp.array([1.0]), key=key, blocks=25, block_size=20
        ... )
        >>> result = certificate_from_maxima(
        ...     sample, key=key, blocks=20, holdout=5, method=MLE(), content=0.97,
        ...     confidence=0.97, fit_key=None, threshold=None, began=time.perf_counter(),
        ... )
        >>> result.blocks, result.holdout, result.maxima.shape
        (20, 5, (20,))
    """
    fit_maxima = sample.maxima[:blocks].copy()
    holdout_maxima = sample.maxima[blocks:].copy()
    timings = {"sampling_s": float(sample.timings.get("sampling", 0.0))}
    fit: GEVFit | None = None
    soundness: Soundness | None = None
    prob_bounded: float | None = None
    endpoint_bound: float | None = None
    stated: StatedBound | None = None
    checks: dict[str, Any] = {}
    check_warnings: list[str] = []
    if sample.total_failures:
        bounds: dict[str, float | None] = dict.fromkeys(RULES, math.inf)
        bound: float | None = math.inf
    elif np.ptp(fit_maxima) == 0.0:
        stated = constant_bound(fit_maxima, content, confidence)
        bounds = dict.fromkeys(RULES)
        bounds["guarded"] = bounds["order"] = stated.bound
        bound = stated.bound
    else:
        tick = time.perf_counter()
        if method.needs_key and fit_key is None:
            fit_key = jax.random.fold_in(key, _FIT_STREAM)
        try:
            fit = fit_gev(fit_maxima, method, key=fit_key)
        except ValueError as error:
            raise ValueError(
                f"cannot fit a GEV to the {blocks} block maxima of {sample.metric!r} "
                f"({sample.kind}): {error}"
            ) from None
        stated = guarded_bounds(fit_maxima[None, :], content, confidence)[0]
        bounds = {
            "guarded": stated.bound,
            "calibrated": stated.calibrated,
            **{rule: fit.bound(content, confidence, rule) for rule in ("coherent", "paper")},  # type: ignore[arg-type]
            "order": stated.order,
        }
        bound = stated.bound
        checks, extra, check_warnings = _fit_checks(
            sample,
            fit,
            holdout_maxima,
            key=key,
            blocks=blocks,
            content=content,
            confidence=confidence,
        )
        bounds.update(extra)
        prob_bounded = float(fit.prob_bounded())
        if prob_bounded >= confidence:
            endpoint_bound = float(fit.endpoint_bound(confidence))
        timings["fit_s"] = time.perf_counter() - tick
        if holdout:
            tick = time.perf_counter()
            soundness = ks_soundness(fit, holdout_maxima, level=confidence, alpha=_KS_ALPHA)
            timings["soundness_s"] = time.perf_counter() - tick
    exceedances = None
    level = bound if threshold is None else threshold
    if level is not None and math.isfinite(level):
        exceedances = Exceedances.count_above(sample, level, confidence)
    timings["total_s"] = time.perf_counter() - began
    fingerprint = sample.problem_fingerprint or {}
    provenance = {
        "design_hash": sample.design_hash,
        "problem_fingerprint": fingerprint.get("digest"),
        "problem_fingerprint_parts": fingerprint.get("parts"),
        "key_data": list(sample.key_data),
        "key_impl": str(jax.random.key_impl(key)),
        "fit_key_data": None
        if fit_key is None
        else np.asarray(jax.random.key_data(fit_key)).ravel().tolist(),
        "sizes": {
            "blocks": blocks,
            "holdout": holdout,
            "block_size": sample.block_size,
            "simulations": sample.simulations,
            "fit_blocks": [0, blocks - 1],
            "holdout_blocks": [blocks, blocks + holdout - 1] if holdout else None,
        },
        "method": method.name,
        "fit_options": method.settings(),
        "devices": sample.devices,
        "chunk_blocks": sample.chunk_blocks,
        "resumed_blocks": sample.resumed_blocks,
        "executor": sample.executor,
        "precision": sample.precision,
        "versions": versions(),
        "utc": now(),
        "timings": timings,
    }
    if sample.vary is not None:
        # What ||Δφ|| in the slope is: the command line adds the names' scales.
        provenance["slope_norm"] = (
            f"Euclidean over the entries of {', '.join(sample.vary)}, unweighted"
        )
    unstated = Certificate(
        kind=sample.kind,
        metric=sample.metric,
        vary=sample.vary,
        maxima=fit_maxima,
        holdout_maxima=holdout_maxima,
        content=content,
        confidence=confidence,
        blocks=blocks,
        holdout=holdout,
        block_size=sample.block_size,
        simulations=sample.simulations,
        failures=sample.total_failures,
        failed_blocks=tuple(sample.failed_blocks),
        fit=fit,
        bounds=bounds,
        bound=bound,
        prob_bounded=prob_bounded,
        endpoint_bound=endpoint_bound,
        soundness=soundness,
        statement="",
        provenance=provenance,
        stated=stated,
        exceedances=exceedances,
        diagnostics=checks,
    )
    return dataclasses.replace(unstated, statement=statement(unstated, check_warnings))
