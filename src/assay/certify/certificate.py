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
"""

from __future__ import annotations

import dataclasses
import datetime
import importlib.metadata
import json
import math
import os
import platform
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import jax
import numpy as np
from jaxtyping import Float

from assay._io import atomic_write_json
from assay._precision import Precision
from assay._types import Design, Key
from assay.certify.fit_methods import MLE, FitMethod, choose_fit_method
from assay.certify.gev import GEVFit, fit_gev
from assay.certify.rules import (
    RULES,
    STATED_RULE,
    StatedBound,
    clopper_pearson,
    guarded_bounds,
    order_bounds,
)
from assay.certify.sampling import (
    BlockMaxima,
    ProblemSpec,
    Progress,
    block_maxima,
    slope_maxima,
)
from assay.certify.soundness import Soundness, ks_soundness
from assay.problem import DesignProblem, check_key

__all__ = ["RULES", "Certificate", "Exceedances", "certify", "sensitivity"]

_FIT_STREAM = 2**32 - 1
"""`fold_in(key, _FIT_STREAM)` is the Bayesian fit's key when no `fit_key` is given; block
indices stay below 2**31, so it never equals a block's key."""

_KS_ALPHA = 0.05
_DIAGNOSTICS_STREAM = 2**32 - 2
"""`fold_in(key, _DIAGNOSTICS_STREAM)` draws the diagnostics' simulations (no block's key)."""
_FORMAT = "assay-certificate-2"
"""Version 2 added `stated`, `exceedances` and `diagnostics`; version 1 files still load."""


# --- the certificate ----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Exceedances:
    """Runs above a threshold among all of a certificate's simulations: exact and model-free.

    Attributes:
        threshold: the threshold (by default the stated bound).
        count: samples strictly above it, over every block (held-out blocks included).
        exact: whether `count` is exact; it is a lower bound when some block had more values
            above the threshold than the sampler keeps (`sampling.TOP_VALUES`).
        samples: the samples counted (runs, or pairs of runs for sensitivity).
        level: the confidence of the interval.
        low: the Clopper-Pearson lower limit of the exceedance probability per sample.
        high: the Clopper-Pearson upper limit (two-sided at `level`).
    """

    threshold: float
    count: int
    exact: bool
    samples: int
    level: float
    low: float
    high: float

    @classmethod
    def count_above(cls, sample: BlockMaxima, threshold: float, level: float) -> Exceedances:
        """Count `sample`'s values above `threshold` with a `level` Clopper-Pearson interval."""
        count, exact = sample.exceedances(threshold)
        samples = sample.blocks * sample.block_size
        low, high = clopper_pearson(count, samples, level)
        return cls(float(threshold), count, exact, samples, level, low, high)

    def sentence(self, units: str) -> str:
        """E.g. "3 of 1,200,000 runs exceed 0.21 (probability per run at most 7.2e-06, ...)"."""
        at_least = "" if self.exact else "at least "
        return (
            f"{at_least}{self.count:,} of {self.samples:,} {units} exceed "
            f"{_number(self.threshold)} "
            f"(probability per sample {_number(self.low)} to {_number(self.high)}, "
            f"{_percent(self.level)} Clopper-Pearson)"
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return dict(self.__dict__)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Exceedances:
        """Inverse of `to_dict`."""
        return cls(
            threshold=float(data["threshold"]),
            count=int(data["count"]),
            exact=bool(data["exact"]),
            samples=int(data["samples"]),
            level=float(data["level"]),
            low=float(data["low"]),
            high=float(data["high"]),
        )


@dataclasses.dataclass(frozen=True, eq=False)
class Certificate:
    """What `certify` or `sensitivity` found, with everything needed to check it later.

    Attributes:
        kind: `"worst-case"` (Algorithm 1) or `"sensitivity"` (Algorithm 2).
        metric: the certified metric (the J of the slopes for sensitivity).
        vary: the varied exogenous names (sensitivity), else `None`.
        maxima: the fitted block maxima, block order (blocks `0 .. blocks-1`).
        holdout_maxima: the held-out block maxima (blocks `blocks .. blocks+holdout-1`).
        content: fraction of blocks the bound covers.
        confidence: confidence of the bound (also the KS tests' level).
        blocks: fitted blocks.
        holdout: held-out blocks.
        block_size: samples per block (pairs for sensitivity).
        simulations: simulations behind the certificate, held-out blocks included.
        failures: failed samples (non-finite metric or slope), all blocks.
        failed_blocks: indices of the blocks with failures.
        fit: the GEV fit of `maxima`, `None` when there were failures.
        bounds: rule -> bound for every rule of `assay.certify.rules.RULES` (`None` where a
            rule has no answer, e.g. too few blocks for `order`); `inf` for every rule when
            there were failures.
        bound: the stated bound (rule `"guarded"`): see `stated` for which number it is and why.
        stated: the stated bound's rule and reason (`None` when there were failures).
        prob_bounded: P(ξ < 0) under the fit.
        endpoint_bound: a `confidence` upper limit of the fitted distribution's end point, set
            only when P(ξ<0) >= `confidence`. It is the GEV model's extrapolation beyond the
            data, not a guarantee that no run exceeds it.
        exceedances: the samples above a threshold (by default the stated bound) among all
            simulations, with a Clopper-Pearson interval: the model-free companion of the bound.
        diagnostics: JSON-ready checks of the fit (Anderson-Darling on the held-out blocks,
            block-size stability, GEV diagnostic plots' data, a threshold model), by name.
        soundness: one-sided KS tests of the fit against the held-out maxima.
        statement: one sentence saying what the bound means.
        provenance: design hash, the problem's fingerprint (`problem_fingerprint`, its
            digest, and `problem_fingerprint_parts`; see `assay.fingerprint`), key data,
            sizes, versions, UTC time and timings.
    """

    kind: Literal["worst-case", "sensitivity"]
    metric: str
    vary: tuple[str, ...] | None
    maxima: Float[np.ndarray, " blocks"]
    holdout_maxima: Float[np.ndarray, " holdout"]
    content: float
    confidence: float
    blocks: int
    holdout: int
    block_size: int
    simulations: int
    failures: int
    failed_blocks: tuple[int, ...]
    fit: GEVFit | None
    bounds: Mapping[str, float | None]
    bound: float | None
    prob_bounded: float | None
    endpoint_bound: float | None
    soundness: Soundness | None
    statement: str
    provenance: Mapping[str, Any]
    stated: StatedBound | None = None
    exceedances: Exceedances | None = None
    diagnostics: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def level(self) -> float:
        """The level of the bound and of the KS tests (the paper's 97%): `confidence`."""
        return self.confidence

    @property
    def credibly_bounded(self) -> bool:
        """Whether P(ξ < 0) reaches `confidence` and the end point's upper limit is finite.

        Evidence about the tail of block maxima under the GEV model, not a proof of bounded
        support: a Gaussian noise can give a fitted ξ < 0 and still no finite supremum.
        """
        return (
            self.prob_bounded is not None
            and self.prob_bounded >= self.confidence
            and self.endpoint_bound is not None
            and math.isfinite(self.endpoint_bound)
        )

    # --- serialization --------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (inf as Python's JSON writes it); inverse of `from_dict`."""
        return {
            "format": _FORMAT,
            "kind": self.kind,
            "metric": self.metric,
            "vary": None if self.vary is None else list(self.vary),
            "maxima": np.asarray(self.maxima, dtype=np.float64).tolist(),
            "holdout_maxima": np.asarray(self.holdout_maxima, dtype=np.float64).tolist(),
            "content": self.content,
            "confidence": self.confidence,
            "blocks": self.blocks,
            "holdout": self.holdout,
            "block_size": self.block_size,
            "simulations": self.simulations,
            "failures": self.failures,
            "failed_blocks": list(self.failed_blocks),
            "fit": None if self.fit is None else self.fit.to_dict(),
            "bounds": dict(self.bounds),
            "bound": self.bound,
            "prob_bounded": self.prob_bounded,
            "endpoint_bound": self.endpoint_bound,
            "soundness": None if self.soundness is None else self.soundness.to_dict(),
            "statement": self.statement,
            "provenance": _plain(self.provenance),
            "stated": None if self.stated is None else self.stated.to_dict(),
            "exceedances": None if self.exceedances is None else self.exceedances.to_dict(),
            "diagnostics": _plain(dict(self.diagnostics)),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Certificate:
        """A certificate from `to_dict`'s output."""
        if data.get("format") not in (_FORMAT, "assay-certificate-1"):
            raise ValueError(
                f"not an assay certificate: format is {data.get('format')!r}, expected {_FORMAT!r}"
            )
        stated = data.get("stated")
        exceedances = data.get("exceedances")
        return cls(
            kind=data["kind"],
            metric=str(data["metric"]),
            vary=None if data["vary"] is None else tuple(data["vary"]),
            maxima=np.asarray(data["maxima"], dtype=np.float64),
            holdout_maxima=np.asarray(data["holdout_maxima"], dtype=np.float64),
            content=float(data["content"]),
            confidence=float(data["confidence"]),
            blocks=int(data["blocks"]),
            holdout=int(data["holdout"]),
            block_size=int(data["block_size"]),
            simulations=int(data["simulations"]),
            failures=int(data["failures"]),
            failed_blocks=tuple(int(b) for b in data["failed_blocks"]),
            fit=None if data["fit"] is None else GEVFit.from_dict(data["fit"]),
            bounds={rule: _optional_float(value) for rule, value in data["bounds"].items()},
            bound=_optional_float(data["bound"]),
            prob_bounded=_optional_float(data["prob_bounded"]),
            endpoint_bound=_optional_float(data["endpoint_bound"]),
            soundness=None if data["soundness"] is None else Soundness.from_dict(data["soundness"]),
            statement=str(data["statement"]),
            provenance=dict(data["provenance"]),
            stated=None if stated is None else StatedBound.from_dict(stated),
            exceedances=None if exceedances is None else Exceedances.from_dict(exceedances),
            diagnostics=dict(data.get("diagnostics") or {}),
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the certificate as JSON, atomically and synced to disk (`assay._io`).

        Example:
            >>> path = certificate.save(tmp_path / "certificate.json")
            >>> Certificate.load(path).bound == certificate.bound
            True
        """
        path = Path(path)
        atomic_write_json(path, self.to_dict(), indent=1)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Certificate:
        """Read a certificate written by `save`."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"no certificate at {str(path)!r}")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as error:
            raise ValueError(f"{str(path)!r} is not JSON: {error}") from None
        return cls.from_dict(data)

    def bound_rows(self) -> list[tuple[str, float | None, str]]:
        """(label, number, what the number is) for every bound rule and the end point.

        One place for the rows the terminal table and the HTML report show.
        """
        rows = []
        for rule, meaning in RULES.items():
            marker = " (stated)" if rule == STATED_RULE else ""
            rows.append((f"bound, {rule} rule{marker}", self.bounds.get(rule), meaning))
        rows.append(
            (
                "fitted end point, upper limit",
                self.endpoint_bound,
                "the GEV model's extrapolation of the largest value, not a guarantee that no "
                "run exceeds it; given only when P(ξ<0) reaches the confidence",
            )
        )
        return rows

    def summary_table(self) -> str:
        """The certificate's numbers as an aligned two-column table, for a terminal."""
        rows: list[tuple[str, str]] = [
            ("kind", self.kind),
            ("metric", self.metric),
        ]
        if self.vary is not None:
            rows.append(("varied names", ", ".join(self.vary)))
        rows += [
            ("blocks x block size", f"{self.blocks:,} x {self.block_size:,}"),
            ("held-out blocks", f"{self.holdout:,}"),
            ("simulations", f"{self.simulations:,}"),
            ("precision", str(self.provenance.get("precision", "double"))),
            ("failed simulations", f"{self.failures:,}"),
            ("content / confidence", f"{_percent(self.content)} / {_percent(self.confidence)}"),
        ]
        if self.fit is not None:
            fit = self.fit
            rows += [
                (f"GEV fit ({fit.method}) mu", f"{fit.mu:.6g} (se {fit.se_mu:.3g})"),
                ("sigma", f"{fit.sigma:.6g} (se {fit.se_sigma:.3g})"),
                ("xi", f"{fit.xi:.6g} (se {fit.se_xi:.3g})"),
                ("P(xi < 0)", _number(self.prob_bounded)),
            ]
        for name, value, meaning in self.bound_rows():
            rows.append((name, f"{_number(value)}  ({meaning})"))
        if self.stated is not None:
            rows.append(("why this bound", self.stated.reason))
        if self.exceedances is not None:
            units = "pairs" if self.kind == "sensitivity" else "runs"
            rows.append(("runs above threshold", self.exceedances.sentence(units)))
        if self.soundness is not None:
            for row in _soundness_rows(self.soundness):
                rows.append(
                    (
                        f"KS {row.get('name', '')}",
                        f"D={_number(row.get('statistic'))} p={_number(row.get('p_value'))} "
                        f"{'REJECTED' if row.get('rejected') else 'not rejected'}",
                    )
                )
        if self.fit is not None:
            rows += [("fit warning", warning) for warning in self.fit.warnings]
        width = max(len(name) for name, _ in rows)
        lines = [f"{name:<{width}}  {value}" for name, value in rows]
        return "\n".join([*lines, "", self.statement])


# --- helpers ------------------------------------------------------------------------------------


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


def _plain(value: Any) -> Any:
    """Numpy and tuples to plain JSON types."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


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


def _versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for package in ("assay", "jax", "jaxlib", "numpyro", "scipy", "numpy"):
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = "unknown"
    return versions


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


# --- statements ---------------------------------------------------------------------------------


def _names(vary: Sequence[str]) -> str:
    return vary[0] if len(vary) == 1 else "(" + ", ".join(vary) + ")"


def _statement(
    *,
    kind: str,
    metric: str,
    vary: tuple[str, ...] | None,
    content: float,
    confidence: float,
    blocks: int,
    holdout: int,
    block_size: int,
    simulations: int,
    failures: int,
    failed_blocks: Sequence[int],
    stated: StatedBound | None,
    prob_bounded: float | None,
    endpoint_bound: float | None,
    soundness: Soundness | None,
    exceedances: Exceedances | None,
    warnings: Sequence[str] = (),
) -> str:
    units = "random pairs of runs" if kind == "sensitivity" else "runs"
    if kind == "sensitivity":
        assert vary is not None
        what = f"slope |Δ{metric}| / ||Δφ|| over {_names(vary)}"
    else:
        what = metric
    if failures:
        shown = ", ".join(str(b) for b in failed_blocks[:5])
        shown += " ..." if len(failed_blocks) > 5 else ""
        return (
            f"No finite bound is certified: {failures:,} of {simulations:,} simulations gave a "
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
            if kind == "sensitivity":
                notes.append(
                    f"the fitted slope distribution's upper end point is at most "
                    f"{_number(endpoint_bound)}: a model extrapolation, not a proof that "
                    f"{metric}∘S is Lipschitz in {_names(vary or ())} with that constant"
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
    if exceedances is not None:
        notes.append(exceedances.sentence("pairs" if kind == "sensitivity" else "runs"))
    else:
        notes.append(f"{simulations:,} simulations")
    if soundness is not None:
        optimistic, conservative = _ks_verdicts(soundness)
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


# --- the shared pipeline ------------------------------------------------------------------------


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


def _constant_maxima(maxima: np.ndarray, content: float, confidence: float) -> StatedBound:
    """Every block's maximum at one value (a metric saturated at a limit): no GEV can be
    fitted, and the order statistic (that value) is the distribution-free bound."""
    orders = order_bounds(maxima[None, :], content, confidence)
    value = float(maxima[0])
    if orders is None:
        return StatedBound(
            None,
            None,
            f"no bound: all {maxima.size} block maxima equal {value:.6g} (an atom), so no GEV "
            "can be fitted, and they are too few for a distribution-free bound",
            None,
            None,
            True,
            False,
            None,
        )
    return StatedBound(
        value,
        "order",
        f"order statistic: all {maxima.size} block maxima equal {value:.6g} (an atom, e.g. a "
        "saturated metric), so no GEV can be fitted",
        None,
        value,
        False,
        False,
        None,
    )


def _certificate(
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
        stated = _constant_maxima(fit_maxima, content, confidence)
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
    statement = _statement(
        kind=sample.kind,
        metric=sample.metric,
        vary=sample.vary,
        content=content,
        confidence=confidence,
        blocks=blocks,
        holdout=holdout,
        block_size=sample.block_size,
        simulations=sample.simulations,
        failures=sample.total_failures,
        failed_blocks=sample.failed_blocks,
        stated=stated,
        prob_bounded=prob_bounded,
        endpoint_bound=endpoint_bound,
        soundness=soundness,
        exceedances=exceedances,
        warnings=check_warnings,
    )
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
        "versions": _versions(),
        "utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "timings": timings,
    }
    if sample.vary is not None:
        # What ||Δφ|| in the slope is: the command line adds the names' scales.
        provenance["slope_norm"] = (
            f"Euclidean over the entries of {', '.join(sample.vary)}, unweighted"
        )
    return Certificate(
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
        statement=statement,
        provenance=provenance,
        stated=stated,
        exceedances=exceedances,
        diagnostics=checks,
    )


# --- entry points -------------------------------------------------------------------------------


def certify(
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
    nonfinite: Literal["error", "inf"] = "error",
    store: str | os.PathLike[str] | None = None,
    progress: Progress | None = None,
    fit_key: Key | None = None,
    fit_options: Mapping[str, Any] | None = None,
    chunk_blocks: int | None = None,
    executor: Any = None,
    problem_spec: ProblemSpec | str | None = None,
    precision: Precision = "double",
    threshold: float | None = None,
) -> Certificate:
    """Certify the worst case of a metric of a design (the paper's Algorithm 1).

    Samples `blocks + holdout` block maxima (`block_maxima`, block `b` from `fold_in(key, b)`),
    fits a GEV to the first `blocks`, bounds them by every rule in `RULES` (the `guarded` one
    is stated), estimates P(ξ<0), bounds the end point when the tail is credibly bounded
    (P(ξ<0) >= `confidence`), and tests the fit on the `holdout` later blocks (one-sided KS).

    Args:
        problem: the design problem.
        design: the design to certify.
        key: a JAX key; block `b` uses `fold_in(key, b)`.
        metric: `"cost"` or a name in `problem.metrics`.
        blocks: fitted blocks (at least 10).
        block_size: simulations per block.
        holdout: further blocks for the KS soundness tests (0 skips them).
        method: how the GEV is fitted: `MLE()` or `Bayes(chains=..., warmup=..., draws=...)`
            (NumPyro NUTS), or its name, `"mle"` or `"bayes"` (that method with its defaults).
        content: the fraction of blocks whose maximum the bound covers.
        confidence: the confidence of the bound, and the KS tests' level.
        nonfinite: `"error"` refuses failed simulations with a `ValueError`; `"inf"` counts them
            as `+inf` and the certificate then states that no finite bound holds.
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
        precision: `"double"` or `"single"` (simulate in float32: faster, for a simulator
            that computes in its inputs' precision; see `block_maxima`). `"double"` needs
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
    began = time.perf_counter()
    chosen, content, confidence = _check_common(
        blocks, holdout, method, fit_options, content, confidence, executor
    )
    key = check_key(key)
    sample = block_maxima(
        problem,
        design,
        key=key,
        metric=metric,
        blocks=int(blocks) + int(holdout),
        block_size=block_size,
        chunk_blocks=chunk_blocks,
        nonfinite=nonfinite,
        store=store,
        progress=progress,
        executor=executor,
        problem_spec=problem_spec,
        precision=precision,
    )
    return _certificate(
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


def sensitivity(
    problem: DesignProblem,
    design: Design,
    *,
    key: Key,
    metric: str = "cost",
    vary: Sequence[str] | None = None,
    nominal: Mapping[str, Any] | None = None,
    blocks: int = 1000,
    block_size: int = 1000,
    holdout: int = 200,
    method: FitMethod | Literal["mle", "bayes"] = "mle",
    content: float = 0.97,
    confidence: float = 0.97,
    nonfinite: Literal["error", "inf"] = "error",
    store: str | os.PathLike[str] | None = None,
    progress: Progress | None = None,
    fit_key: Key | None = None,
    fit_options: Mapping[str, Any] | None = None,
    chunk_blocks: int | None = None,
    executor: Any = None,
    problem_spec: ProblemSpec | str | None = None,
    precision: Precision = "double",
    threshold: float | None = None,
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
    began = time.perf_counter()
    chosen, content, confidence = _check_common(
        blocks, holdout, method, fit_options, content, confidence, executor
    )
    key = check_key(key)
    sample = slope_maxima(
        problem,
        design,
        key=key,
        metric=metric,
        vary=vary,
        nominal=nominal,
        blocks=int(blocks) + int(holdout),
        block_size=block_size,
        chunk_blocks=chunk_blocks,
        nonfinite=nonfinite,
        store=store,
        progress=progress,
        executor=executor,
        problem_spec=problem_spec,
        precision=precision,
    )
    return _certificate(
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
