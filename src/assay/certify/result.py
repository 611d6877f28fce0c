"""The `Certificate` value `certify` and `sensitivity` return, and its `Exceedances`: their
fields, JSON form (`to_dict`, `from_dict`, `save`, `load`), bound rows and terminal table."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
from jaxtyping import Float

from assay._io import atomic_write_json
from assay.certify.challenged import Challenge
from assay.certify.gev import GEVFit
from assay.certify.maxima import BlockMaxima
from assay.certify.records import Record
from assay.certify.rules import RULES, STATED_RULE, StatedBound, clopper_pearson
from assay.certify.soundness import Soundness
from assay.certify.statement import _number, _percent, _soundness_rows

__all__ = ["Certificate", "Exceedances"]

_FORMAT = "assay-certificate-2"
"""Version 2 added `stated`, `exceedances` and `diagnostics`; version 1 files still load."""


@dataclasses.dataclass(frozen=True)
class Exceedances(Record):
    """Runs above a threshold among all of a certificate's simulations: exact and model-free.

    `to_dict` and `from_dict` are `Record`'s.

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
        challenge: a failure-mode search against `endpoint_bound` (`assay.challenge`), or
            `None` when none was run; when it found a run above the end point, the statement
            says the end point is refuted.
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
    challenge: Challenge | None = None

    @property
    def level(self) -> float:
        """The level of the bound and of the KS tests (the paper's 97%): `confidence`."""
        return self.confidence

    @property
    def units(self) -> str:
        """What one simulation of this certificate is: "pairs" (of runs, for a sensitivity
        certificate) or "runs"."""
        return "pairs" if self.kind == "sensitivity" else "runs"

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
            "challenge": None if self.challenge is None else self.challenge.to_dict(),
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
        challenge = data.get("challenge")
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
            challenge=None if challenge is None else Challenge.from_dict(challenge),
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
            rows.append(("runs above threshold", self.exceedances.sentence(self.units)))
        if self.challenge is not None:
            rows.append(("end point challenged", self.challenge.sentence(self.units)))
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
