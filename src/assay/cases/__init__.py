"""Built-in design problems, and loading a case from a name or a `file.py:factory` spec.

A case is a `Case` value (`assay.cases.Case`): the factory of its problem, the metric it
certifies, its sensitivity study, its figures and the names of its design entries. Each
built-in case module, and any problem file, defines one `CASE = Case(...)`; `load_case` is the
one place it is found, `load_problem` the one place a problem is made from a spec, and
`certified_metric` the one rule for which metric is certified. A problem file with only a
factory is a case with nothing else.

A problem file that still defines the loose attributes of older versions (`CERTIFY_METRIC`,
`SENSITIVITY`, `figures`, `run_figure`) instead of `CASE` is read as before, with a
`FutureWarning` (shown by default, unlike a `DeprecationWarning`, so that a command-line user
sees it too) that says which `CASE` to write; making its problem (`load_problem`) reads only
the factory and says nothing.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
import inspect
import sys
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from types import ModuleType
from typing import Any

from assay.cases._case import Case, SensitivityStudy
from assay.problem import DesignProblem

__all__ = [
    "CASES",
    "Case",
    "SensitivityStudy",
    "certified_metric",
    "load_case",
    "load_problem",
]

CASES: dict[str, str] = {
    "agv": "assay.cases.agv",
    "manipulation": "assay.cases.manipulation",
    "toy": "assay.cases.toy",
}
"""The built-in cases: name -> the module that defines its `CASE`."""

_LOOSE_ATTRIBUTES = ("CERTIFY_METRIC", "SENSITIVITY", "figures", "run_figure")
"""What a problem file defined before `Case`, in the order `Case` takes them."""


def load_case(spec: str) -> Case:
    """The case a spec names: a built-in case (`"agv"`) or `path/to/file.py:factory`.

    A problem file's case is its `CASE`, with the factory the spec names (a file may hold
    several factories, e.g. a small and a full problem, that share one `CASE`); a file without
    `CASE` is a case with only that factory.

    Raises:
        ValueError: the spec names no case, the file or its factory does not exist, `CASE` is
            not a `Case`, a loose attribute of older versions is not of its kind, or the file
            defines `CASE` beside a loose `CERTIFY_METRIC` or `SENSITIVITY` that says
            something else (it is not read beside `CASE`).

    Example:
        >>> case = load_case("agv")
        >>> case.certify_metric, case.design_names[:2], callable(case.figures)
        ('max_estimation_error', ('k_p', 'v_scale'), True)
    """
    return _case(spec, warn=True)


def _case(spec: str, warn: bool) -> Case:
    """`load_case`; `warn=False` keeps quiet about a file's loose attributes (`load_problem`
    reads only the factory, so making a problem from such a file says nothing)."""
    if spec in CASES:
        case = importlib.import_module(CASES[spec]).CASE
        if not isinstance(case, Case):  # pragma: no cover - guards the built-in cases
            raise RuntimeError(f"{CASES[spec]}.CASE is not an assay.cases.Case")
        return case
    module, factory = _file_factory(spec)
    where = getattr(module, "__file__", None) or spec
    case = getattr(module, "CASE", None)
    if case is None:
        return _loose_case(module, factory, where, warn)
    if not isinstance(case, Case):
        raise ValueError(
            f"{where}: CASE must be an assay.cases.Case (from assay.cases import Case; "
            f"CASE = Case(factory, ...)), got {type(case).__name__}"
        )
    _check_beside(module, case, where)
    return case if case.factory is factory else dataclasses.replace(case, factory=factory)


def load_problem(spec: str, **options: Any) -> DesignProblem:
    """The problem a spec names: a built-in case (`"agv"`) or `path/to/file.py:factory`.

    Options are passed to the case's factory; an option the factory does not take is an error.
    The problem gets the case's `design_names` (`Case.named`).

    Example:
        >>> load_problem("toy").name
        'toy'
    """
    case = _case(spec, warn=False)
    accepted = inspect.signature(case.factory).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in accepted.values())
    unknown = [name for name in options if name not in accepted and not takes_any]
    if unknown:
        raise ValueError(
            f"{spec} does not take the option(s) {unknown}; it takes {sorted(accepted) or 'none'}"
        )
    problem = case.factory(**options)
    if not isinstance(problem, DesignProblem):
        raise ValueError(
            f"{spec} returned {type(problem).__name__}, expected an assay.DesignProblem"
        )
    return case.named(problem)


def certified_metric(
    spec: str,
    given: str | None = None,
    problem: DesignProblem | None = None,
    *,
    requirement: str | None = None,
) -> str:
    """The metric certified for a case: `given`, else "requirement" where a requirement is
    given, else the case's `certify_metric`, else "cost".

    The one rule for every command that certifies (`assay run`, `assay certify`, `assay
    sensitivity`, whose slopes are of this metric) and for `RunConfig.certified_metric`.

    Args:
        spec: the case, a built-in name or `path/to/file.py:factory`.
        given: the metric asked for (`--metric`, `RunConfig.metric`); `None` leaves the choice
            to the case.
        problem: the case's problem, to check the metric is one of its metrics; `None` does
            not check.
        requirement: the STL requirement the problem's metric "requirement" is the violation
            of (`--spec`, `RunConfig.spec`), which a `given` metric overrides; `None`: none.

    Raises:
        ValueError: the metric is not one of `problem`'s; the message says whether it was
            given (or is the requirement's) or is the case's `certify_metric`, and lists the
            problem's metrics.

    Example:
        >>> certified_metric("agv"), certified_metric("agv", "cost"), certified_metric("toy")
        ('max_estimation_error', 'cost', 'cost')
        >>> certified_metric("agv", requirement="G(clearance > 0)")
        'requirement'
    """
    if given is None and requirement is not None:
        given = "requirement"
    metric = given if given is not None else load_case(spec).certify_metric or "cost"
    if problem is not None and metric not in problem.metric_functions:
        known = sorted(problem.metric_functions)
        if given is not None:
            raise ValueError(f"metric must be a metric of {problem.name}: {known}, got {given!r}")
        raise ValueError(
            f"{spec}: the case certifies {metric!r} (its certify_metric), which is not a "
            f"metric of {problem.name}: {known}; set certify_metric to one of these (or give "
            "the metric to certify)"
        )
    return metric


# --- problem files ------------------------------------------------------------------------------


def _file_factory(spec: str) -> tuple[ModuleType, Callable[..., Any]]:
    """The module of a `path/to/file.py:factory` spec, imported once per process and file,
    and the factory it names."""
    path_text, separator, name = spec.rpartition(":")
    if not separator or not path_text.endswith(".py"):
        raise ValueError(
            f"unknown case {spec!r}: give a built-in case ({', '.join(sorted(CASES))}) or "
            "path/to/file.py:factory"
        )
    path = Path(path_text)
    if not path.is_file():
        raise ValueError(f"problem file {path} does not exist")
    module_name = _module_name(path)
    module = sys.modules.get(module_name)
    if module is None or not callable(getattr(module, name, None)):
        module_spec = importlib.util.spec_from_file_location(module_name, path)
        if module_spec is None or module_spec.loader is None:
            raise ValueError(f"cannot import {path} as a Python module")
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[module_name] = module
        module_spec.loader.exec_module(module)
    factory = getattr(module, name, None)
    if not callable(factory):
        raise ValueError(f"{path} has no function {name!r}")
    return module, factory


def _module_name(path: Path) -> str:
    """The module name of a problem file: the same in every process for the same file (a hash
    of its resolved path, so that pickles made in one process name it in another).

    Example:
        >>> _module_name(Path("/a/b.py")) == _module_name(Path("/a/../a/b.py"))
        True
    """
    digest = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:16]
    return f"assay_user_problem_{digest}"


def _loose_case(module: ModuleType, factory: Callable[..., Any], where: str, warn: bool) -> Case:
    """The case of a file without `CASE`: its factory, and the loose attributes of older
    versions if it defines any (with a `FutureWarning` that says which `CASE` to write)."""
    found = {name: getattr(module, name) for name in _LOOSE_ATTRIBUTES if hasattr(module, name)}
    if not found:
        return Case(factory)
    metric = found.get("CERTIFY_METRIC")
    if metric is not None and not (isinstance(metric, str) and metric):
        raise ValueError(
            f"{where}: CERTIFY_METRIC must be the name of one of the problem's metrics (a "
            f"non-empty string), got {metric!r}"
        )
    study = found.get("SENSITIVITY")
    if study is not None:
        _check_study(study, where)
        study = SensitivityStudy(vary=list(study["vary"]), nominal=study.get("nominal") or {})
    for name in ("figures", "run_figure"):
        hook = found.get(name)
        if hook is not None and not callable(hook):
            raise ValueError(f"{where}: {name} must be a function, got {type(hook).__name__}")
    fields = {
        "CERTIFY_METRIC": "certify_metric=CERTIFY_METRIC",
        "SENSITIVITY": "sensitivity=SensitivityStudy(**SENSITIVITY)",
        "figures": "figures=figures",
        "run_figure": "run_figure=run_figure",
    }
    imports = "Case, SensitivityStudy" if "SENSITIVITY" in found else "Case"
    written = ", ".join([factory.__name__, *(fields[name] for name in found)])
    if warn:
        # At one place in assay (`load_case`), so Python shows it once per file and process.
        warnings.warn(
            f"{where} defines {', '.join(found)} as module attributes, which a later version "
            "of assay will no longer read; define the case instead, after the factory: "
            f"`from assay.cases import {imports}` and `CASE = Case({written})`",
            FutureWarning,
            stacklevel=3,
        )
    return Case(
        factory,
        certify_metric=metric,
        sensitivity=study,
        figures=found.get("figures"),
        run_figure=found.get("run_figure"),
    )


def _check_beside(module: ModuleType, case: Case, where: str) -> None:
    """Refuse a `CERTIFY_METRIC` or `SENSITIVITY` beside `CASE` that says something else than
    `CASE` (it is not read, and would look as if it were)."""
    metric = getattr(module, "CERTIFY_METRIC", None)
    if metric is not None and metric != case.certify_metric:
        raise ValueError(
            f"{where}: CERTIFY_METRIC = {metric!r} is not read beside CASE, whose "
            f"certify_metric is {case.certify_metric!r}; give the metric to CASE "
            "(Case(..., certify_metric=...)) and delete CERTIFY_METRIC"
        )
    study = getattr(module, "SENSITIVITY", None)
    if study is None:
        return
    vary = study.get("vary") if isinstance(study, Mapping) else None
    said = None if case.sensitivity is None else list(case.sensitivity.vary)
    if vary is None or said is None or list(vary) != said:
        raise ValueError(
            f"{where}: SENSITIVITY is not read beside CASE, whose sensitivity varies "
            f"{said if said is not None else 'nothing (sensitivity=None)'}; give the study to "
            "CASE (Case(..., sensitivity=SensitivityStudy(**SENSITIVITY))) or delete SENSITIVITY"
        )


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
