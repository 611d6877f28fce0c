"""Built-in design problems, and loading a problem from a name or a `file.py:factory` spec.

A case is a module with a `problem(**options) -> DesignProblem` factory. The registry names the
module, so listing cases imports nothing heavy. Besides its factory a case module may define
optional hooks (`CERTIFY_METRIC`, `SENSITIVITY`, `figures`, `run_figure`); `case_hooks` is the
one place they are read, and `certified_metric` the one rule for which metric is certified.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import inspect
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from types import ModuleType
from typing import Any

from assay.problem import DesignProblem

CASES: dict[str, tuple[str, str]] = {
    "agv": ("assay.cases.agv", "beacon placement and gains for AGV navigation (paper case 1)"),
    "manipulation": (
        "assay.cases.manipulation",
        "two-robot box pushing with a learned planner (paper case 2)",
    ),
    "toy": ("assay.cases.toy", "one feedback gain for a noisy first-order system (seconds to run)"),
}


def load_problem(spec: str, **options: Any) -> DesignProblem:
    """The problem a spec names: a built-in case (`"agv"`) or `path/to/file.py:factory`.

    Options are passed to the factory; an option the factory does not take is an error.

    Example:
        >>> load_problem("toy").name
        'toy'
    """
    factory = _factory(spec)
    accepted = inspect.signature(factory).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in accepted.values())
    unknown = [name for name in options if name not in accepted and not takes_any]
    if unknown:
        raise ValueError(
            f"{spec} does not take the option(s) {unknown}; it takes {sorted(accepted) or 'none'}"
        )
    problem = factory(**options)
    if not isinstance(problem, DesignProblem):
        raise ValueError(
            f"{spec} returned {type(problem).__name__}, expected an assay.DesignProblem"
        )
    return problem


def case_module(spec: str) -> ModuleType:
    """The module a spec's factory lives in, where the case keeps its hooks (read them with
    `case_hooks`).

    Example:
        >>> case_module("agv").__name__
        'assay.cases.agv'
    """
    return sys.modules[_factory(spec).__module__]


@dataclasses.dataclass(frozen=True)
class CaseHooks:
    """What a case module tells the commands and the pipeline besides its factory.

    Every hook is optional; a module that defines none gets all `None`. Each field is read from
    the module attribute named in brackets.

    Attributes:
        certify_metric: [`CERTIFY_METRIC`] the metric `assay run`, `assay certify` and
            `assay sensitivity` certify when none is given, e.g. `"max_estimation_error"`;
            `None` certifies the cost. `certified_metric` applies the rule.
        sensitivity: [`SENSITIVITY`] the sensitivity study `assay run` adds on the optimized
            design and `assay sensitivity` runs without `--vary`: `{"vary": [names],
            "nominal": {name: value}}`, the names varied and the values at which every other
            name is held ("nominal" may be left out when every name varies).
        figures: [`figures`] `figures(problem, designs, key, **options) -> {file name:
            Figure}`, the case's own figures of a run; it gets the case options it names.
        run_figure: [`run_figure`] `run_figure(problem, design, exogenous, **options) ->
            Figure`, one run (its draws, without a batch axis) drawn as a figure, for each worst
            run of a certificate (`assay.pipeline.write_worst_runs`); it gets the case options
            it names.

    Example:
        >>> hooks = case_hooks("manipulation")
        >>> hooks.certify_metric, sorted(hooks.sensitivity["vary"])[0], callable(hooks.figures)
        ('cost', 'friction_box_ground', True)
    """

    certify_metric: str | None = None
    sensitivity: Mapping[str, Any] | None = None
    figures: Callable[..., Mapping[str, Any]] | None = None
    run_figure: Callable[..., Any] | None = None


def case_hooks(spec: str) -> CaseHooks:
    """The optional hooks of the case a spec names, each checked for its type.

    Raises:
        ValueError: a hook the module defines is not of its kind (`CERTIFY_METRIC` not a
            name, `SENSITIVITY` not a study, `figures` or `run_figure` not a function); the
            message names the module's file.

    Example:
        >>> case_hooks("agv").certify_metric, case_hooks("toy").certify_metric
        ('max_estimation_error', None)
    """
    module = case_module(spec)
    where = getattr(module, "__file__", None) or spec
    metric = getattr(module, "CERTIFY_METRIC", None)
    if metric is not None and not (isinstance(metric, str) and metric):
        raise ValueError(
            f"{where}: CERTIFY_METRIC must be the name of one of the problem's metrics (a "
            f"non-empty string), got {metric!r}"
        )
    study = getattr(module, "SENSITIVITY", None)
    if study is not None:
        _check_study(study, where)
    hooks = {name: getattr(module, name, None) for name in ("figures", "run_figure")}
    for name, hook in hooks.items():
        if hook is not None and not callable(hook):
            raise ValueError(f"{where}: {name} must be a function, got {type(hook).__name__}")
    return CaseHooks(certify_metric=metric, sensitivity=study, **hooks)


def _check_study(study: Any, where: str) -> None:
    expected = '{"vary": ["name", ...], "nominal": {"name": value, ...}}'
    vary = study.get("vary") if isinstance(study, Mapping) else None
    names_ok = isinstance(vary, list | tuple) and bool(vary)
    if not names_ok or not all(isinstance(name, str) for name in vary or ()):
        raise ValueError(f"{where}: SENSITIVITY must be {expected}, got {study!r}")
    unknown = sorted(set(study) - {"vary", "nominal"})
    nominal = study.get("nominal")
    if unknown or not (nominal is None or isinstance(nominal, Mapping)):
        found = f"unknown key(s) {unknown}" if unknown else f"nominal {nominal!r}"
        raise ValueError(f"{where}: SENSITIVITY must be {expected}, got {found}")


def certified_metric(
    spec: str, given: str | None = None, problem: DesignProblem | None = None
) -> str:
    """The metric certified for a case: `given`, else the case's `CERTIFY_METRIC`, else "cost".

    The one rule for every command that certifies (`assay run`, `assay certify`, `assay
    sensitivity`, whose slopes are of this metric) and for `RunConfig.certified_metric`.

    Args:
        spec: the case, a built-in name or `path/to/file.py:factory`.
        given: the metric asked for (`--metric`, `RunConfig.metric`); `None` leaves the choice
            to the case.
        problem: the case's problem, to check the metric is one of its metrics; `None` does
            not check.

    Raises:
        ValueError: the metric is not one of `problem`'s; the message says whether it was
            given or is the case's `CERTIFY_METRIC`, and lists the problem's metrics.

    Example:
        >>> certified_metric("agv"), certified_metric("agv", "cost"), certified_metric("toy")
        ('max_estimation_error', 'cost', 'cost')
    """
    metric = given if given is not None else case_hooks(spec).certify_metric or "cost"
    if problem is not None and metric not in problem.metric_functions:
        known = sorted(problem.metric_functions)
        if given is not None:
            raise ValueError(f"metric must be a metric of {problem.name}: {known}, got {given!r}")
        raise ValueError(
            f"{spec} sets CERTIFY_METRIC = {metric!r}, which is not a metric of "
            f"{problem.name}: {known}; set it to one of these (or give the metric to certify)"
        )
    return metric


def _factory(spec: str) -> Any:
    if spec in CASES:
        return importlib.import_module(CASES[spec][0]).problem
    path_text, separator, name = spec.rpartition(":")
    if not separator or not path_text.endswith(".py"):
        raise ValueError(
            f"unknown case {spec!r}: give a built-in case ({', '.join(sorted(CASES))}) or "
            "path/to/file.py:factory"
        )
    path = Path(path_text)
    if not path.is_file():
        raise ValueError(f"problem file {path} does not exist")
    module_name = f"assay_user_problem_{abs(hash(path.resolve()))}"
    if module_name in sys.modules:
        factory = getattr(sys.modules[module_name], name, None)
        if callable(factory):
            return factory
    module_spec = importlib.util.spec_from_file_location(module_name, path)
    if module_spec is None or module_spec.loader is None:
        raise ValueError(f"cannot import {path} as a Python module")
    module = importlib.util.module_from_spec(module_spec)
    sys.modules[module_name] = module
    module_spec.loader.exec_module(module)
    factory = getattr(module, name, None)
    if not callable(factory):
        raise ValueError(f"{path} has no function {name!r}")
    return factory
