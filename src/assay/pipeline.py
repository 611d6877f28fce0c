"""The main job, written once for every case: optimize, certify before and after, summarize, plot.

`run` and `ablate` take a `RunConfig`, which is what `assay run --config run.toml` reads and what
every run directory stores as `config.toml`, so a run can be reproduced from its directory.

Every setting is checked before any work starts: its value when the `RunConfig` is made
(`check_settings`, which the command line also uses for the settings of its other commands), the
problem, the metric and the run directory in `RunConfig.validate`, which `run` and `ablate` call
first, so a refused run writes nothing. A setting that is not allowed raises `SettingError`, a
`ValueError` that names the setting and what it allows.
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import logging
import math
import os
import re
import time
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from assay import _keys
from assay._io import atomic_write_bytes, atomic_write_json
from assay._precision import check_precision
from assay.candidates import SCREEN_BLOCKS, lowest_bound, screen_candidates, winning_result
from assay.cases import SensitivityStudy, certified_metric, load_case, load_problem
from assay.certify.certificate import Certificate, certify, sensitivity
from assay.certify.fit_methods import FIT_METHODS
from assay.objective import GRADIENTS
from assay.optimize import (
    CONSTRAINED_METHODS,
    METHODS,
    OptimizeResult,
    Status,
    held_out_figures,
    optimize,
)
from assay.problem import DesignProblem
from assay.report.html import write_report
from assay.risk import Risk, from_variance_weight, parse_risk
from assay.runs import now, versions, write_optimization
from assay.stl import Requirement

logger = logging.getLogger(__name__)


# --- settings -----------------------------------------------------------------------------------


class SettingError(ValueError):
    """A setting that is not allowed: which one, what was given and what is allowed.

    `str(error)` names the setting as `RunConfig` does (`block_size`); `named` names it as the
    caller knows it (the command line: `--block-size`).

    Attributes:
        setting: the setting's name (a `RunConfig` field, or `out` for the output).
        given: the value given.
        allowed: what is allowed, a phrase that follows "must be".
        reason: why the value is refused, where "must be" does not say it all; else "".

    Example:
        >>> error = SettingError("block_size", 0, "an integer >= 1")
        >>> str(error), error.named("--block-size")
        ('block_size must be an integer >= 1, got 0', '--block-size must be an integer >= 1, got 0')
    """

    def __init__(self, setting: str, given: Any, allowed: str, reason: str = "") -> None:
        self.setting, self.given, self.allowed, self.reason = setting, given, allowed, reason
        super().__init__(self.named(setting))

    def __reduce__(self) -> tuple[Any, ...]:
        return SettingError, (self.setting, self.given, self.allowed, self.reason)

    def named(self, name: str) -> str:
        """The message, with the setting called `name`."""
        text = f"{name} must be {self.allowed}, got {self.given!r}"
        if "\n" in self.reason:  # a parse error with its caret: on lines of its own
            return f"{text}:\n{self.reason}"
        return f"{text} ({self.reason})" if self.reason else text


def _integer(minimum: int) -> Callable[[Any], bool]:
    def check(value: Any) -> bool:
        integer = not isinstance(value, bool) and isinstance(value, int | np.integer)
        return integer and bool(value >= minimum)

    return check


def _number(value: Any) -> bool:
    return (
        not isinstance(value, bool)
        and isinstance(value, int | float | np.integer | np.floating)
        and math.isfinite(value)
    )


def _level(value: Any) -> bool:
    return _number(value) and 0.0 < value < 1.0


def _name(value: Any) -> bool:
    return isinstance(value, str) and value.strip() != ""


def _options(value: Any) -> bool:
    return isinstance(value, Mapping) and all(
        isinstance(name, str) and isinstance(option, bool | int | float | str)
        for name, option in value.items()
    )


_SETTINGS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "case": (_name, "a built-in case name or path/to/file.py:factory"),
    "options": (
        _options,
        "a table of the case's factory options with numbers, booleans or text as values",
    ),
    "samples": (_integer(1), "an integer >= 1"),
    "variance_weight": (
        lambda v: v is None or (_number(v) and v >= 0),
        "a finite number >= 0 (the risk mean + variance_weight * variance)",
    ),
    "risk": (
        lambda v: v is None or isinstance(v, str),
        'a risk of the cost and metrics, e.g. "mean + 0.1*variance + 2*cvar(0.99)" (docs/risk.md)',
    ),
    "method": (lambda v: v in METHODS, f"one of {list(METHODS)}"),
    "gradient": (
        lambda v: v in GRADIENTS,
        '"ad" (automatic differentiation) or "fd" (finite differences)',
    ),
    "seed": (lambda v: _integer(0)(v) and v < _keys.SEED_LIMIT, "an integer in [0, 2**63)"),
    "max_iterations": (_integer(1), "an integer >= 1"),
    "starts": (_integer(1), "an integer >= 1 (1: the case's design alone)"),
    "candidates": (
        _integer(1),
        "an integer >= 1 (1: the best start by objective; M: the best of M screened by their "
        "certificates)",
    ),
    "metric": (
        lambda v: v is None or _name(v),
        "a metric name (left out: the case's own choice, else cost)",
    ),
    "blocks": (_integer(10), "an integer >= 10 (a GEV fit needs at least 10 block maxima)"),
    "block_size": (_integer(1), "an integer >= 1 (simulations per block)"),
    "holdout": (
        lambda v: _integer(0)(v) and (v == 0 or v >= 5),
        "0 (no soundness tests) or an integer >= 5",
    ),
    "precision": (
        lambda v: v in ("double", "single"),
        '"double" or "single" (float32 certification)',
    ),
    "fit": (lambda v: v in FIT_METHODS, '"mle" (maximum likelihood) or "bayes" (NUTS)'),
    "content": (_level, "a number in (0, 1), e.g. 0.97"),
    "confidence": (_level, "a number in (0, 1), e.g. 0.97"),
    "threshold": (
        lambda v: v is None or _number(v),
        "a finite number (left out: the stated bound)",
    ),
    "spec": (
        lambda v: v is None or _name(v),
        "an STL requirement on the case's signals, e.g. "
        '"G(clearance > 0) & F(goal_distance < 0.5)"',
    ),
}


def check_settings(problem: DesignProblem | None = None, /, **settings: Any) -> None:
    """Check run settings by name before any work: each value against what it allows, and,
    given the problem, the metric and the method against the problem.

    The names are `RunConfig`'s fields; pass any of them. `RunConfig` checks all of its own, and
    the command line checks the settings of its other commands (`certify`, `optimize`, ...)
    with this function, so each setting is checked by one rule everywhere.

    Args:
        problem: the loaded problem, to check `metric` (a metric of the problem) and `method`
            (one that honours the problem's constraints) against; None checks values only.
        **settings: the settings to check, by `RunConfig` field name.

    Raises:
        SettingError: the first setting that is not allowed.
        ValueError: a name that is not a setting.

    Example:
        >>> check_settings(blocks=100, holdout=0, content=0.97)
        >>> try:
        ...     check_settings(blocks=5)
        ... except SettingError as error:
        ...     print(error)
        blocks must be an integer >= 10 (a GEV fit needs at least 10 block maxima), got 5
    """
    unknown = sorted(set(settings) - set(_SETTINGS))
    if unknown:
        raise ValueError(f"unknown setting(s) {unknown}; known: {sorted(_SETTINGS)}")
    for name, value in settings.items():
        allows, allowed = _SETTINGS[name]
        if not allows(value):
            raise SettingError(name, value, allowed)
    risk = _setting_risk(settings.get("risk"))
    if risk is not None and settings.get("variance_weight") is not None:
        raise SettingError(
            "risk",
            settings["risk"],
            "left out where variance_weight is given",
            f"variance_weight = {settings['variance_weight']!r} is the risk mean + "
            f"{settings['variance_weight']!r}*variance; give one of the two",
        )
    candidates, starts = settings.get("candidates"), settings.get("starts")
    if candidates is not None and starts is not None and candidates > starts:
        raise SettingError(
            "candidates",
            candidates,
            f"at most starts = {starts}",
            "each candidate is the optimum of a start; raise starts (--starts) to screen more",
        )
    samples = settings.get("samples")
    if risk is None and "variance_weight" in settings:
        weight = settings["variance_weight"]
        risk = from_variance_weight(0.1 if weight is None else weight)
    if samples is not None and risk is not None:
        try:
            risk.check_samples(samples)
        except ValueError as error:
            raise SettingError(
                "samples", samples, f"enough runs for the risk {risk}", str(error)
            ) from None
    if problem is None:
        return
    if risk is not None:
        try:
            risk.check(problem)
        except ValueError as error:
            raise SettingError("risk", settings["risk"], _SETTINGS["risk"][1], str(error)) from None
    metric = settings.get("metric")
    if metric is not None and metric not in problem.metric_functions:
        raise SettingError(
            "metric", metric, f"a metric of {problem.name}: {sorted(problem.metric_functions)}"
        )
    method = settings.get("method")
    if method is not None and problem.constraints is not None and method not in CONSTRAINED_METHODS:
        raise SettingError(
            "method",
            method,
            f"one of {list(CONSTRAINED_METHODS)}",
            f"{problem.name} has constraints, which only these honour",
        )


def _setting_risk(text: str | None) -> Risk | None:
    """The risk of the `risk` setting, or a SettingError with the parse error's position."""
    if text is None:
        return None
    try:
        return parse_risk(text)
    except ValueError as error:
        raise SettingError("risk", text, _SETTINGS["risk"][1], str(error)) from None


def check_output(path: str | Path, kind: str = "folder", setting: str = "out") -> Path:
    """Check before any work that `path` can be written, without writing anything.

    Args:
        path: a folder (`kind="folder"`: it may not exist yet) or a file (`kind="file"`: it is
            replaced atomically, so its folder must be writable).
        kind: "folder" or "file".
        setting: the setting's name in the `SettingError`.

    Returns:
        `path` as a `Path`.

    Raises:
        SettingError: the path is a file where a folder is wanted (or the reverse), lies under a
            file, or its nearest existing folder is not writable.

    Example:
        >>> check_output(tmp_path / "runs" / "new").name
        'new'
    """
    if kind not in ("folder", "file"):
        raise ValueError(f'kind must be "folder" or "file", got {kind!r}')
    path = Path(path)
    allowed = f"a {kind} assay can create or write"
    if kind == "folder" and path.exists() and not path.is_dir():
        raise SettingError(setting, str(path), allowed, "it is a file")
    if kind == "file" and path.is_dir():
        raise SettingError(setting, str(path), allowed, "it is a folder")
    nearest = path.absolute() if kind == "folder" else path.absolute().parent
    while not nearest.exists():
        nearest = nearest.parent
    if not nearest.is_dir():
        raise SettingError(setting, str(path), allowed, f"{nearest} is a file")
    if not os.access(nearest, os.W_OK | os.X_OK):
        raise SettingError(setting, str(path), allowed, f"{nearest} is not writable")
    if kind == "file" and path.exists() and not os.access(path, os.W_OK):
        raise SettingError(setting, str(path), allowed, "it is not writable")
    return path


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

    def __post_init__(self) -> None:
        check_settings(
            **{field.name: getattr(self, field.name) for field in dataclasses.fields(self)}
        )

    def validate(self, out: str | Path | None = None) -> DesignProblem:
        """Check what the run needs beyond the settings' values, before any work; the problem.

        The values were checked when the configuration was made. This loads the problem (an
        unknown case or option fails here), checks the certified metric and the method against
        it and, given `out`, that the run directory can be written. `run` and `ablate` call it
        before they write anything, so a refused run leaves no files behind.

        Raises:
            SettingError: the metric, the method or `out` is not allowed.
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
        check_settings(problem, metric=self.metric, method=self.method, risk=self.risk)
        certified_metric(self.case, self._metric_asked(), problem)
        check_precision(self.precision, problem.design)
        if out is not None:
            check_output(out)
        return problem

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
            raise SettingError("spec", self.spec, _SETTINGS["spec"][1], str(error)) from None

    def certified_metric(self) -> str:
        """The metric to certify: `metric`, else "requirement" with a `spec`, else the case's
        `certify_metric`, else "cost" (`assay.cases.certified_metric`, the rule of every
        command)."""
        return certified_metric(self.case, self._metric_asked())

    def _metric_asked(self) -> str | None:
        return self.metric if self.metric is not None or self.spec is None else "requirement"

    def problem_spec(self) -> tuple[str, dict[str, Any]] | None:
        """How a remote executor's workers load the problem themselves: `(case, options)`;
        `None` (the problem travels by value, `assay.shipping`) when a `spec` adds to it."""
        return (self.case, self.options) if self.spec is None else None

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


def run(
    config: RunConfig,
    out: str | Path,
    progress: Callable[[str, int, int], None] | None = None,
    executor: Any = None,
) -> dict[str, Any]:
    """Optimize the design, certify the initial and the optimized one, and write a run directory.

    The directory gets `config.toml`, `design.json`, `history.csv`, `optimize.json`,
    `certificate-initial.json`, `certificate-optimized.json`, `summary.json` (with the design's
    entry names), `worst_runs.json` (`write_worst_runs`), figures and `report.html`. Every
    stage saves as it goes (the optimizer's checkpoint, the block maxima), so running again with
    the same directory resumes an interrupted run.

    With `config.candidates = M > 1`, the M best distinct optima of the starts are screened
    first (`assay.candidates`: `maxima-candidate-K.npz` and `certificate-candidate-K.json` for
    start K, on the seed's screening key), and the one of lowest screened bound is the
    optimized design: design.json, optimize.json, the figures and the full certificate are
    its. summary.json's `candidates` lists them (start, flat design, objective, mean,
    variance, terms, status, screen size, bound, statement, `winner`); it is empty with
    `candidates = 1`.

    `executor` (an `assay.executors` executor, None: this process) is where the
    certification's blocks are simulated; the numbers do not depend on it.

    Everything is checked first (`RunConfig.validate`): a refused run writes nothing. Each
    stage draws from its own key of the seed (`assay._keys`).

    Returns:
        The summary: `initial` and `optimized` (mean, variance, bound), `improvement` (initial
        bound / optimized bound), `candidates` and `timings` (compile, optimize, certify, in
        seconds; certify includes the screening).
    """
    out = Path(out)
    problem = config.validate(out)
    text = config.to_toml()
    metric = config.certified_metric()
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "config.toml", text.encode())

    result = optimize(
        problem,
        key=_keys.optimization_key(config.seed),
        samples=config.samples,
        risk=config.objective_risk(),
        method=config.method,
        gradient=config.gradient,
        max_iterations=config.max_iterations,
        starts=config.starts,
        checkpoint=out / "optimize-checkpoint.npz",
    )

    started = time.perf_counter()
    # What every certificate of the run shares: sizes, fit, precision and where blocks run.
    common: dict[str, Any] = dict(
        metric=metric,
        blocks=config.blocks,
        block_size=config.block_size,
        holdout=config.holdout,
        precision=config.precision,
        method=config.fit,
        content=config.content,
        confidence=config.confidence,
        fit_key=_keys.fit_key(config.seed),
        executor=executor,
        problem_spec=config.problem_spec(),
    )
    candidates: list[dict[str, Any]] = []
    if config.candidates > 1 and result.status is not Status.INTERRUPTED:
        result, candidates = _choose_by_certificate(config, problem, result, out, progress, common)
    write_optimization(out, problem, result, config.case, config.options)
    if result.status is Status.INTERRUPTED:
        raise KeyboardInterrupt
    certificates = {}
    for label, design in [("initial", problem.design), ("optimized", result.design)]:
        logger.info("certifying the %s design: %s", label, metric)
        certificates[label] = certify(
            problem,
            design,
            key=_keys.certification_key(config.seed),
            store=out / f"maxima-{label}.npz",
            progress=_stage_progress(progress, f"certify {label}"),
            threshold=config.threshold,
            **common,
        )
        certificates[label].save(out / f"certificate-{label}.json")
    study = config.sensitivity_study()
    if study is not None:
        logger.info("sensitivity of the optimized design to %s", ", ".join(study.vary))
        certificates["sensitivity"] = sensitivity(
            problem,
            result.design,
            key=_keys.sensitivity_key(config.seed),
            vary=study.vary,
            nominal=study.nominal,
            store=out / "maxima-sensitivity.npz",
            progress=_stage_progress(progress, "sensitivity"),
            **common,
        )
        certificates["sensitivity"].save(out / "certificate-sensitivity.json")
    certify_time = time.perf_counter() - started

    summary = _summary(config, result, certificates, metric, certify_time)
    summary["design_names"] = list(problem.entry_names)
    summary["candidates"] = candidates
    atomic_write_json(out / "summary.json", summary)
    designs = {"initial": problem.design, "optimized": result.design}
    write_worst_runs(config, problem, {**designs, "sensitivity": result.design}, out)
    write_figures(config, problem, {"initial": problem.design, "optimized": result.design}, out)
    write_report(out)
    return summary


def _choose_by_certificate(
    config: RunConfig,
    problem: DesignProblem,
    result: OptimizeResult,
    out: Path,
    progress: Callable[[str, int, int], None] | None,
    common: dict[str, Any],
) -> tuple[OptimizeResult, list[dict[str, Any]]]:
    """The optimization's result with the optimum of lowest screened bound among the
    `config.candidates` best distinct ones as its design (`assay.candidates`), and the
    candidates as summary.json lists them."""
    screened = screen_candidates(
        problem,
        result,
        config.candidates,
        key=_keys.screening_key(config.seed),
        folder=out,
        progress=progress,
        **{**common, "blocks": min(SCREEN_BLOCKS, config.blocks), "holdout": 0},
    )
    winner = screened[lowest_bound([candidate.bound for candidate in screened])]
    logger.info(
        "start %d has the lowest screened bound of %d candidates: %s",
        winner.start,
        len(screened),
        winner.bound,
    )
    held_out = result.held_out
    flat = np.asarray(problem.flatten(winner.result.design), dtype=np.float64)
    best = np.asarray(problem.flatten(result.design), dtype=np.float64)
    if held_out is not None and not np.array_equal(flat, best):
        # The held-out figures are the best-by-objective optimum's: measure the winner's.
        measured = held_out_figures(
            problem,
            config.objective_risk(),
            _keys.optimization_key(config.seed),
            config.samples,
            None,
            {"optimized": flat},
        )
        held_out = {"initial": held_out["initial"], **measured}
    chosen = winning_result(result, winner.start, held_out=held_out)
    return chosen, [candidate.to_dict(candidate is winner) for candidate in screened]


def _stage_progress(
    progress: Callable[[str, int, int], None] | None, stage: str
) -> Callable[[int, int], None] | None:
    if progress is None:
        return None
    return lambda done, total: progress(stage, done, total)


def _summary(
    config: RunConfig,
    result: Any,
    certificates: dict[str, Certificate],
    metric: str,
    certify_time: float,
) -> dict[str, Any]:
    initial, optimized = certificates["initial"].bound, certificates["optimized"].bound
    improvement = (
        initial / optimized
        if initial is not None and optimized not in (None, 0.0) and np.isfinite(initial)
        else None
    )
    return {
        "case": config.case,
        "options": config.options,
        "metric": metric,
        "risk": result.risk,
        "initial": {
            "mean": result.initial_mean,
            "variance": result.initial_variance,
            "terms": result.initial_terms,
            "bound": initial,
        },
        "optimized": {
            "mean": result.mean,
            "variance": result.variance,
            "terms": result.terms,
            "bound": optimized,
        },
        "held_out": result.held_out,
        "improvement": improvement,
        **(
            {
                "sensitivity": {
                    "bound": certificates["sensitivity"].bound,
                    "vary": certificates["sensitivity"].vary,
                }
            }
            if "sensitivity" in certificates
            else {}
        ),
        "statements": {label: c.statement for label, c in certificates.items()},
        "optimization": {
            "status": result.status,
            "iterations": result.iterations,
            "evaluations": result.evaluations,
        },
        "timings": {
            "compile": result.compile_time,
            "optimize": result.run_time,
            "certify": certify_time,
        },
        "provenance": {"versions": versions(), "time": now()},
    }


WORST_RUNS = 5
"""How many worst runs of each certificate `write_worst_runs` keeps."""


def write_worst_runs(
    config: RunConfig, problem: DesignProblem, designs: Mapping[str, Any], out: Path
) -> Path:
    """The worst runs of each certificate in `out`, in `worst_runs.json`, with their figures.

    For each `certificate-LABEL.json` whose design is in `designs`, the block maxima are read
    back from `maxima-LABEL.npz` (nothing is sampled again) and the `WORST_RUNS` worst blocks
    re-simulated (`assay.certify.worst.worst_runs`). `worst_runs.json` maps each label to
    `WorstRuns.to_dict()` plus `"figures"`, the files (relative to `out`) of the worst runs'
    figures: when the case has a `Case.run_figure(problem, design, exogenous, **options)`
    (one run's draws, without a batch axis, to a matplotlib Figure; it gets the case options
    it names), `worst_runs/LABEL-RANK.png` for each worst run of a worst-case certificate
    (rank 1 is the worst; a sensitivity certificate's worst runs are pairs, which the hook
    does not draw). A certificate whose worst runs cannot be found (its store is gone, or
    re-simulating does not give its maxima: blocks run on another platform, say) gets
    `{"error": reason}` instead, and a warning is logged; the run goes on.

    Returns:
        The path of `worst_runs.json`.

    Example:
        >>> config = RunConfig.from_toml("runs/toy")  # doctest: +SKIP
        >>> write_worst_runs(config, config.problem(), designs, Path("runs/toy"))  # doctest: +SKIP
        PosixPath('runs/toy/worst_runs.json')
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from assay.certify.sampling import block_maxima, slope_maxima
    from assay.certify.worst import worst_runs

    hook = load_case(config.case).run_figure
    record: dict[str, Any] = {}
    for label, design in designs.items():
        path = out / f"certificate-{label}.json"
        if not path.exists():
            continue
        certificate = Certificate.load(path)
        store = out / f"maxima-{label}.npz"
        sampled: dict[str, Any] = dict(
            metric=certificate.metric,
            blocks=certificate.blocks + certificate.holdout,
            block_size=certificate.block_size,
            store=store,
            precision=config.precision,
        )
        nominal = None
        try:
            if not store.exists():
                raise ValueError(f"its block maxima store {store.name} is missing")
            if certificate.kind == "sensitivity":
                key = _keys.sensitivity_key(config.seed)
                study = config.sensitivity_study()
                nominal = study.nominal if study is not None else None
                sample = slope_maxima(
                    problem, design, key=key, vary=certificate.vary, nominal=nominal, **sampled
                )
            else:
                key = _keys.certification_key(config.seed)
                sample = block_maxima(problem, design, key=key, **sampled)
            worst = worst_runs(problem, design, key, sample, WORST_RUNS, nominal=nominal)
        except ValueError as error:
            logger.warning("no worst runs for the %s certificate: %s", label, error)
            record[label] = {"error": str(error)}
            continue
        names = []
        if hook is not None and worst.kind == "worst-case":
            (out / "worst_runs").mkdir(exist_ok=True)
            for rank in range(1, worst.count + 1):
                figure = hook(
                    problem, design, worst.draws(rank - 1), **_options_taken(hook, config.options)
                )
                name = f"worst_runs/{label}-{rank}.png"
                figure.savefig(out / name, dpi=110, bbox_inches="tight")
                plt.close(figure)
                names.append(name)
        record[label] = {**worst.to_dict(), "figures": names}
    atomic_write_json(out / "worst_runs.json", record)
    return out / "worst_runs.json"


ROBUSTNESS_RUNS = 4000
"""Runs per design in the histogram of a certified requirement's robustness (requirement.png)."""


def write_figures(
    config: RunConfig, problem: DesignProblem, designs: dict[str, Any], out: Path
) -> list[Path]:
    """The case's own figures (`Case.figures`) and the certificates' CDFs, as PNG files; where
    the certified metric is an STL requirement (`RunConfig.spec`), the histogram of its
    robustness over `ROBUSTNESS_RUNS` runs of each design with the certified worst case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from assay.report.figures import plot_cdf_comparison, plot_certificate_cdf, plot_robustness

    folder = out / "figures"
    folder.mkdir(exist_ok=True)
    written = []
    certificates = {
        label: Certificate.load(out / f"certificate-{label}.json")
        for label in designs
        if (out / f"certificate-{label}.json").exists()
    }
    figures = {}
    if certificates:
        figures["certificate-cdf.png"] = plot_cdf_comparison(certificates)
    if (out / "certificate-sensitivity.json").exists():
        figures["sensitivity-cdf.png"] = plot_certificate_cdf(
            Certificate.load(out / "certificate-sensitivity.json")
        )
    metric = config.certified_metric()
    requirement = getattr(problem.metric(metric), "__self__", None)
    if isinstance(requirement, Requirement):
        phis = problem.sample_exogenous(_keys.figures_key(config.seed), ROBUSTNESS_RUNS)
        robustness = {
            label: -np.asarray(problem.evaluate(design, phis, metric, chunk_size=1000))
            for label, design in designs.items()
        }
        figures["requirement.png"] = plot_robustness(robustness, certificates, requirement.text)
    hook = load_case(config.case).figures
    if hook is not None:
        key = _keys.figures_key(config.seed)
        figures.update(hook(problem, designs, key, **_options_taken(hook, config.options)))
    for name, figure in figures.items():
        path = folder / name
        figure.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(figure)
        written.append(path)
    return written


def _options_taken(function: Callable[..., Any], options: dict[str, Any]) -> dict[str, Any]:
    """The case options a hook names (a figures hook takes the ones it needs, e.g. the variant)."""
    parameters = inspect.signature(function).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()):
        return dict(options)
    return {name: value for name, value in options.items() if name in parameters}


def ablate(config: RunConfig, out: str | Path, executor: Any = None) -> list[dict[str, Any]]:
    """Re-solve with FD instead of AD, and with the mean alone (λ = 0) instead of the run's
    risk, on the same sample set.

    The three optimizations are tasks of `executor` (None: one after another in this process).
    Each takes the configuration's `starts` and keeps the best by objective: `candidates`, a
    choice by certificates, does not apply, since an ablation certifies nothing.
    Each finished run is added to `ablation.json` in `out` at once, and, in this process, each
    run saves its evaluations after every iteration in `out/checkpoints/`: calling `ablate`
    again with the same configuration (after Ctrl-C, say) keeps the finished runs and resumes
    the unfinished one where it stopped. The checkpoints are removed once all three are done.

    Returns:
        One row per run (label, gradient, variance weight, risk, mean, variance, wall time,
        evaluations, iterations, status), also written to `ablation.json` in `out`.
    """
    from assay.executors import LocalExecutor
    from assay.sweep import optimization_task

    out = Path(out)
    config.validate(out)  # a bad setting, case or option fails here, before anything is written
    out.mkdir(parents=True, exist_ok=True)
    risk = config.objective_risk()
    weight = risk.variance_weight
    objective = f"λ = {weight:g}" if weight is not None else str(risk)
    variants = [
        (f"AD, {objective}", "ad", risk),
        (f"FD, {objective}", "fd", risk),
        ("AD, λ = 0", "ad", from_variance_weight(0.0)),
    ]
    identity = config.to_toml()
    path = out / "ablation.json"
    finished = _finished_ablation_rows(path, identity)
    if finished:
        logger.info("ablation: %d of %d runs resumed from %s", len(finished), len(variants), path)
    local = executor is None or isinstance(executor, LocalExecutor)
    checkpoints = out / "checkpoints"
    settings = {
        "samples": config.samples,
        "method": config.method,
        "max_iterations": config.max_iterations,
        "starts": config.starts,
    }
    todo = [variant for variant in variants if variant[0] not in finished]
    items = []
    for label, gradient, variant_risk in todo:
        logger.info("ablation: %s", label)
        task_settings: dict[str, Any] = {**settings, "gradient": gradient, "risk": variant_risk}
        if local:
            checkpoints.mkdir(exist_ok=True)
            task_settings["checkpoint"] = checkpoints / _checkpoint_name(identity, label)
        items.append((config.case, config.options, config.seed, task_settings))

    def rows_in_order() -> list[dict[str, Any]]:
        return [finished[label] for label, _, _ in variants if label in finished]

    def keep(index: int, result: Any) -> None:
        label, gradient, variant_risk = todo[index]
        finished[label] = {
            "run": label,
            "gradient": gradient,
            "variance_weight": variant_risk.variance_weight,
            "risk": str(variant_risk),
            "mean": result.mean,
            "variance": result.variance,
            "wall_time": result.time,
            "evaluations": result.evaluations,
            "iterations": result.iterations,
            "status": result.status,
        }
        atomic_write_json(path, {"config": identity, "rows": rows_in_order()})

    if items:
        (executor or LocalExecutor()).map(optimization_task, items, keep)
    for label, _, _ in variants:
        (checkpoints / _checkpoint_name(identity, label)).unlink(missing_ok=True)
    if checkpoints.is_dir() and not any(checkpoints.iterdir()):
        checkpoints.rmdir()
    return rows_in_order()


def _checkpoint_name(identity: str, label: str) -> str:
    """One checkpoint file per configuration and ablation run."""
    digest = hashlib.sha256(f"{identity}\n{label}".encode()).hexdigest()[:12]
    return f"ablation-{digest}.npz"


def _finished_ablation_rows(path: Path, identity: str) -> dict[str, dict[str, Any]]:
    """The rows of an earlier ablation with this configuration, by run label (none if the file
    is absent or belongs to another configuration)."""
    if not path.exists():
        return {}
    try:
        saved = json.loads(path.read_text())
        rows = saved["rows"]
        same = saved["config"] == identity
    except (OSError, ValueError, KeyError, TypeError):
        raise ValueError(f"cannot read {path}; delete it to start the ablation afresh") from None
    if not same:
        logger.info("ablation: %s belongs to another configuration; starting afresh", path)
        return {}
    return {row["run"]: row for row in rows}
