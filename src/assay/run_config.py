"""`RunConfig`: everything that decides what a run computes, read from and written to TOML.

`assay run --config run.toml` reads one, and every run directory stores its own as
`config.toml`, so a run can be reproduced from its directory. A configuration's values are
checked when it is made (`assay.run_settings.check_settings`), what it needs beyond them (the
problem, the metric, the run directory) by `RunConfig.validate`. The rules that a run and the
commands `assay certify` and `assay sensitivity` share are here too: which settings a
certificate takes (`certificate_options`) and how remote workers get the problem
(`problem_spec`).
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from assay import _keys
from assay._precision import check_precision
from assay.cases import SensitivityStudy, certified_metric, load_case, load_problem
from assay.problem import DesignProblem
from assay.risk import Risk, from_variance_weight, parse_risk
from assay.run_settings import SettingError, allowed, check_output, check_settings

__all__ = ["CERTIFICATE_SETTINGS", "RunConfig", "certificate_options", "problem_spec"]


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything that decides what a run computes.

    Attributes:
        case: a built-in case name or `path/to/file.py:factory`.
        options: keyword options for the case's factory (e.g. `{"variant": "paper"}`).
        samples: the optimization's sample set size N.
        variance_weight: λ, the shorthand for the risk mean + λ * variance (None: 0.1 where
            `risk` is None too).
        risk: what the optimizer minimizes, in the text of `assay.risk.parse_risk`
            (`"mean + 0.1*variance + 2*cvar(0.99, max_estimation_error)"`); a run.toml gives
            it as this text or as a `[risk]` table of terms and weights. Give `risk` or
            `variance_weight`, not both.
        method: the optimization method.
        gradient: "ad" or "fd".
        seed: the seed every stage's key derives from.
        max_iterations: the optimizer's iteration limit.
        starts: optimize from the case's design and `starts - 1` others on the same sample set
            (`assay.optimize(starts=...)`); the best by objective is the optimized design.
        candidates: with `candidates = M > 1` (at most `starts`), the M best distinct optima by
            objective are each certified with a screening certificate of
            `assay.candidates.SCREEN_BLOCKS` blocks (fewer where `blocks` is smaller), no
            held-out blocks and draws of their own; the lowest screened bound is the optimized
            design, which the run then certifies in full (`assay.candidates`). 1: the best by
            objective, unscreened.
        metric: the metric to certify (None: the case's `certify_metric`, else "cost"; see
            `assay.cases.certified_metric`).
        blocks: block maxima to fit.
        block_size: simulations per block.
        holdout: further blocks for the soundness test, never used in the fit.
        precision: "double" or "single": the precision certification simulates in.
        fit: "mle" or "bayes".
        content: fraction of blocks the bound covers.
        confidence: confidence of the bound.
        threshold: the worst-case certificates count the runs above it (None: above their
            stated bound).
        spec: an STL requirement on the case's signals (`assay.stl` text, `Case.signals`):
            the problem's metric "requirement" becomes its violation (the negative
            robustness), and the run certifies it unless `metric` names another.
        challenge: search for runs of the optimized design above its certificate's end point,
            and for pairs above the sensitivity certificate's (`assay.challenge`), where they
            state one.
        falsify: a threshold of the certified metric: the run then studies how the optimized
            design fails above it (`assay.run_failure`: its failure rate with an exact
            interval, the failure modes, the failing draws against the prior). None: no study.
    """

    case: str = "agv"
    options: dict[str, Any] = dataclasses.field(default_factory=dict)
    samples: int = 512
    variance_weight: float | None = None
    risk: str | None = None
    method: str = "L-BFGS-B"
    gradient: str = "ad"
    seed: int = 0
    max_iterations: int = 100
    starts: int = 1
    candidates: int = 1
    metric: str | None = None
    blocks: int = 1000
    block_size: int = 1000
    holdout: int = 200
    precision: str = "double"
    fit: str = "mle"
    content: float = 0.97
    confidence: float = 0.97
    threshold: float | None = None
    spec: str | None = None
    challenge: bool = True
    falsify: float | None = None

    def __post_init__(self) -> None:
        check_settings(**self.settings())

    def settings(self) -> dict[str, Any]:
        """The configuration's settings by field name, in the fields' order.

        Example:
            >>> list(RunConfig(case="toy").settings())[:3]
            ['case', 'options', 'samples']
        """
        return {field.name: getattr(self, field.name) for field in dataclasses.fields(self)}

    def validate(self, out: str | Path | None = None) -> DesignProblem:
        """Check what the run needs beyond the settings' values, before any work; the problem.

        The values were checked when the configuration was made. This loads the problem (an
        unknown case or option fails here), checks the certified metric and the method against
        it and, given `out`, that the run directory can be written. `run` and `ablate` call it
        before they write anything, so a refused run leaves no files behind.

        Raises:
            SettingError: the metric, the method, `falsify` (on a problem whose names are
                drawn jointly) or `out` is not allowed.
            ValueError: the case or its options are not, or the precision cannot run here
                (double precision without JAX's 64-bit mode).

        Example:
            >>> RunConfig(case="toy").validate(tmp_path / "run").name
            'toy'
            >>> try:
            ...     RunConfig(case="toy", metric="speed").validate()
            ... except ValueError as error:
            ...     print(error)
            metric must be a metric of toy: ['cost', 'peak'], got 'speed'
        """
        problem = self.problem()
        check_settings(
            problem, metric=self.metric, method=self.method, risk=self.risk, falsify=self.falsify
        )
        certified_metric(self.case, self.metric, problem, requirement=self.spec)
        check_precision(self.precision, problem.design)
        if out is not None:
            check_output(out)
        return problem

    def check_matches(self, stored: str, path: Path, what: str) -> None:
        """Refuse a file written for another configuration, before any work.

        A run directory's `config.toml` and an ablation's `ablation.json` hold the TOML of the
        configuration that made them. Running another configuration into the same directory
        would mix the two runs' files, so it is an error that says what differs and what to
        do, as every store and checkpoint of assay does.

        Args:
            stored: the TOML text the file was written with.
            path: the file, for the message.
            what: what the file holds, e.g. "a run".

        Raises:
            ValueError: `stored` is not this configuration.

        Example:
            >>> stored, path = RunConfig(case="toy", seed=0).to_toml(), Path("run/config.toml")
            >>> RunConfig(case="toy", seed=0).check_matches(stored, path, "a run")
            >>> try:
            ...     RunConfig(case="toy", seed=1).check_matches(stored, path, "a run")
            ... except ValueError as error:
            ...     print(str(error).replace("; delete", ";\\ndelete"))
            run/config.toml holds a run of another configuration (seed 0, not 1);
            delete it or choose another --out
        """
        current = self.to_toml()
        if stored == current:
            return
        try:
            before, after = tomllib.loads(stored), tomllib.loads(current)
        except tomllib.TOMLDecodeError:
            raise ValueError(
                f"{path} is not a configuration assay wrote; delete it or choose another --out"
            ) from None
        # A setting added after the file was written reads as its default there.
        defaults = {
            field.name: field.default
            for field in dataclasses.fields(self)
            if field.default is not dataclasses.MISSING
        }
        before = {name: before.get(name, defaults.get(name)) for name in [*before, *after]}
        differing = [
            f"{name} {_described(before.get(name))}, not {_described(after.get(name))}"
            for name in dict.fromkeys([*before, *after])
            if before.get(name) != after.get(name)
        ]
        if not differing:
            return
        raise ValueError(
            f"{path} holds {what} of another configuration ({'; '.join(differing)}); delete it "
            "or choose another --out"
        )

    def to_toml(self) -> str:
        """The configuration as TOML text that `RunConfig.from_toml` reads back."""
        lines = []
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name in ("options", "risk") or value is None:
                continue
            lines.append(f"{field.name} = {_toml_value(value)}")
        lines.append("")
        lines.append("[options]")
        lines.extend(f"{name} = {_toml_value(value)}" for name, value in self.options.items())
        if self.risk is not None:
            lines.append("")
            lines.append("[risk]")
            lines.extend(
                f"{_toml_key(term)} = {_toml_value(weight)}"
                for term, weight in parse_risk(self.risk).to_table().items()
            )
        return "\n".join(lines) + "\n"

    @classmethod
    def from_toml(cls, path: str | Path) -> RunConfig:
        """Read a configuration file; unknown keys are an error that lists the known ones."""
        path = Path(path)
        if path.is_dir():
            path = path / "config.toml"
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ValueError(f"configuration file {path} does not exist") from None
        except tomllib.TOMLDecodeError as error:
            raise ValueError(f"{path} is not valid TOML: {error}") from None
        known = {field.name for field in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{path}: unknown setting(s) {unknown}; known: {sorted(known)}")
        if isinstance(data.get("risk"), Mapping):
            try:
                data["risk"] = str(Risk.from_table(data["risk"]))
            except ValueError as error:
                raise ValueError(f"{path}: {error}") from None
        try:
            return cls(**data)
        except SettingError as error:
            raise ValueError(f"{path}: {error}") from None

    def objective_risk(self) -> Risk:
        """The risk the optimizer minimizes: `risk`, else mean + `variance_weight` * variance
        (0.1 where both are None).

        Example:
            >>> print(RunConfig(case="toy", risk="mean + cvar(0.9)").objective_risk())
            mean + cvar(0.9)
            >>> print(RunConfig(case="toy").objective_risk())
            mean + 0.1*variance
        """
        if self.risk is not None:
            return parse_risk(self.risk)
        return from_variance_weight(0.1 if self.variance_weight is None else self.variance_weight)

    def problem(self) -> DesignProblem:
        """The design problem this configuration names (with its `spec`'s requirement)."""
        problem = load_problem(self.case, **self.options)
        if self.spec is None:
            return problem
        try:
            return load_case(self.case).requirement(self.spec, problem)
        except ValueError as error:
            raise SettingError("spec", self.spec, allowed("spec"), str(error)) from None

    def certified_metric(self) -> str:
        """The metric to certify: `metric`, else "requirement" with a `spec`, else the case's
        `certify_metric`, else "cost" (`assay.cases.certified_metric`, the rule of every
        command)."""
        return certified_metric(self.case, self.metric, requirement=self.spec)

    def problem_spec(self) -> tuple[str, dict[str, Any]] | None:
        """How a remote executor's workers load the problem themselves (`problem_spec`)."""
        return problem_spec(self.case, self.options, self.spec)

    def sensitivity_study(self) -> SensitivityStudy | None:
        """The case's sensitivity study (`Case.sensitivity`), if it has one."""
        return load_case(self.case).sensitivity


def _toml_key(key: str) -> str:
    """A TOML key: bare where TOML allows it (`mean`), else quoted (`"cvar(0.99)"`)."""
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else _toml_value(key)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    raise ValueError(f"cannot write {value!r} to a TOML configuration")


def problem_spec(
    case: str, options: dict[str, Any], spec: str | None
) -> tuple[str, dict[str, Any]] | None:
    """How a remote executor's workers load a case's problem themselves: `(case, options)`;
    `None` (the problem travels by value, `assay.shipping`) when a requirement `spec` adds to
    it.

    Example:
        >>> problem_spec("agv", {}, None), problem_spec("agv", {}, "G(clearance > 0)")
        (('agv', {}), None)
    """
    return (case, options) if spec is None else None


CERTIFICATE_SETTINGS = {
    "blocks": "blocks",
    "block_size": "block_size",
    "holdout": "holdout",
    "precision": "precision",
    "fit": "method",
    "content": "content",
    "confidence": "confidence",
}
"""The settings that every certificate of a run takes, by `RunConfig` field, each with its
keyword of `assay.certify` and `assay.sensitivity` (the fit, `fit`, is their `method`)."""


def _described(value: Any) -> str:
    """A configuration value as a difference names it (`none` where a file leaves it out)."""
    return "none" if value is None else repr(value)


def certificate_options(settings: Mapping[str, Any]) -> dict[str, Any]:
    """The keyword arguments of `assay.certify` and `assay.sensitivity` that settings named as
    `RunConfig`'s fields decide: the `CERTIFICATE_SETTINGS` and the fit key of `seed`
    (`assay._keys.fit_key`), so that `assay run` and `assay certify` with one seed fit alike.

    Example:
        >>> options = certificate_options(RunConfig(case="toy", fit="bayes").settings())
        >>> options["method"], sorted(options)[:4]
        ('bayes', ['block_size', 'blocks', 'confidence', 'content'])
    """
    options = {keyword: settings[name] for name, keyword in CERTIFICATE_SETTINGS.items()}
    return {**options, "fit_key": _keys.fit_key(settings["seed"])}
