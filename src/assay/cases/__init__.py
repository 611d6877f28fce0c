"""Built-in design problems, and loading a problem from a name or a `file.py:factory` spec.

A case is a module with a `problem(**options) -> DesignProblem` factory. The registry names the
module, so listing cases imports nothing heavy.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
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
    """The module a spec's factory lives in: where a case keeps `CERTIFY_METRIC`,
    `SENSITIVITY` and its `figures` hook, read by the run pipeline.

    Example:
        >>> case_module("agv").CERTIFY_METRIC
        'max_estimation_error'
    """
    return sys.modules[_factory(spec).__module__]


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
