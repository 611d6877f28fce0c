"""The words of a certificate: the sentence that states its bound, and the number formats that
sentence, the exceedances' sentence and the terminal table share."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from assay.certify.soundness import Soundness

if TYPE_CHECKING:
    from assay.certify.result import Certificate

__all__ = ["statement"]


def _percent(x: float) -> str:
    return f"{100 * x:.4g}%"


def _number(x: float | None) -> str:
    if x is None:
        return "n/a"
    if math.isinf(x):
        return "infinite" if x > 0 else "-infinite"
    return f"{x:.3g}"


def _soundness_rows(soundness: Soundness) -> list[dict[str, Any]]:
    """The KS rows as dicts, from `Soundness.to_dict()`."""
    rows = soundness.to_dict().get("rows", [])
    result = []
    for row in rows:
        if isinstance(row, Mapping):
            result.append({str(k).replace("-", "_").replace(" ", "_"): v for k, v in row.items()})
    return result


def _ks_verdicts(soundness: Soundness) -> tuple[bool, bool]:
    """(falsely optimistic, conservative): the rejections of the upper and lower level tests."""
    rows = _soundness_rows(soundness)
    optimistic = bool(getattr(soundness, "optimistic", rows and rows[0].get("rejected")))
    conservative = bool(
        getattr(soundness, "conservative", len(rows) > 1 and rows[1].get("rejected"))
    )
    return optimistic, conservative


def _names(vary: Sequence[str]) -> str:
    return vary[0] if len(vary) == 1 else "(" + ", ".join(vary) + ")"


def statement(certificate: Certificate, warnings: Sequence[str] = ()) -> str:
    """The one sentence that says what a certificate's bound means, from its numbers.

    Args:
        certificate: the certificate (its `statement` field is not read).
        warnings: further notes to state, e.g. the fit's checks' warnings.

    Returns:
        The sentence: the claim, then the notes in parentheses.

    Example:
        >>> statement(certificate).startswith("With 97% confidence, at least 97% of blocks")
        True
    """
    kind, metric, vary = certificate.kind, certificate.metric, certificate.vary
    stated, content, confidence = certificate.stated, certificate.content, certificate.confidence
    prob_bounded, endpoint_bound = certificate.prob_bounded, certificate.endpoint_bound
    simulations, block_size = certificate.simulations, certificate.block_size
    units = "random pairs of runs" if kind == "sensitivity" else "runs"
    if kind == "sensitivity":
        assert vary is not None
        what = f"slope |Δ{metric}| / ||Δφ|| over {_names(vary)}"
    else:
        what = metric
    if certificate.failures:
        failed_blocks = certificate.failed_blocks
        shown = ", ".join(str(b) for b in failed_blocks[:5])
        shown += " ..." if len(failed_blocks) > 5 else ""
        return (
            f"No finite bound is certified: {certificate.failures:,} of {simulations:,} "
            f"simulations gave a "
            f"non-finite {metric} (in blocks {shown}), so the largest {what} must be treated as "
            "unbounded until those runs are fixed."
        )
    assert stated is not None
    bound = stated.bound
    if bound is None or math.isnan(bound):
        return (
            f"No bound is certified for the largest {what} in blocks of {block_size:,} {units}: "
            f"{stated.reason.removeprefix('no bound: ')}."
        )
    head = (
        f"With {_percent(confidence)} confidence, at least {_percent(content)} of blocks of "
        f"{block_size:,} {units} have a largest {what}"
    )
    if math.isinf(bound):
        claim = f"{head} that no finite level bounds (the fitted tail is too heavy)"
    else:
        claim = f"{head} at or below {_number(bound)}"
    notes = [f"by the {stated.reason}"]
    if prob_bounded is not None:
        finite_end = endpoint_bound is not None and math.isfinite(endpoint_bound)
        if prob_bounded >= confidence and finite_end:
            assert endpoint_bound is not None
            refuted = certificate.challenge is not None and certificate.challenge.refuted
            if kind == "sensitivity" and refuted:
                assert certificate.challenge is not None
                notes.append(
                    f"the fitted slope distribution's upper end point would be at most "
                    f"{_number(endpoint_bound)}, but a search over pairs found a slope of "
                    f"{_number(certificate.challenge.worst)}: the end point is refuted"
                )
            elif kind == "sensitivity":
                notes.append(
                    f"the fitted slope distribution's upper end point is at most "
                    f"{_number(endpoint_bound)}: a model extrapolation, not a proof that "
                    f"{metric}∘S is Lipschitz in {_names(vary or ())} with that constant"
                )
            elif refuted:
                assert certificate.challenge is not None
                notes.append(
                    f"the fitted distribution's upper end point would be at most "
                    f"{_number(endpoint_bound)}, but a search found a run at "
                    f"{_number(certificate.challenge.worst)}: the end point is refuted"
                )
            else:
                notes.append(
                    f"the fitted distribution's upper end point is at most "
                    f"{_number(endpoint_bound)}: a model extrapolation, not a guarantee that "
                    "no run exceeds it"
                )
        elif prob_bounded >= confidence:
            notes.append(
                f"P(ξ<0)={prob_bounded:.2f}, but the end point's upper confidence limit is "
                "infinite, so no end point is stated"
            )
        else:
            tail = f"the fitted tail is not credibly bounded, P(ξ<0)={prob_bounded:.2f}"
            if kind == "sensitivity":
                tail += f", so {metric}∘S may not be Lipschitz in {_names(vary or ())}"
            notes.append(tail)
    if certificate.exceedances is not None:
        notes.append(certificate.exceedances.sentence(certificate.units))
    else:
        notes.append(f"{simulations:,} simulations")
    holdout = certificate.holdout
    if certificate.soundness is not None:
        optimistic, conservative = _ks_verdicts(certificate.soundness)
        if optimistic:
            notes.append(
                f"WARNING: a KS test on {holdout:,} held-out blocks finds the fit falsely "
                "optimistic, so the bound may be too low"
            )
        elif conservative:
            notes.append(f"held-out KS tests on {holdout:,} blocks find the fit conservative")
        else:
            notes.append(f"the fit passes KS tests on {holdout:,} held-out blocks")
    notes += list(warnings)
    return f"{claim} ({'; '.join(notes)})."
