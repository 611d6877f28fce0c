"""How a task's problem reaches the process that simulates it.

A task that runs in the caller's process uses the caller's problem itself. A task that leaves it
(an executor pickles it to send it to a worker, as Ray and Dask do) carries either

- the problem's spec, when the caller gave one (`problem_spec=("agv", {})` or
  `"path/to/file.py:factory"`): the worker loads the problem with `assay.cases.load_problem`; or
- the problem itself, pickled once by cloudpickle, the way Ray and Dask ship functions: a
  problem built in memory (a notebook, a script, `freeze` or `dataclasses.replace` of a case)
  runs on a cluster as it is. Functions of modules the workers can import (assay's cases, an
  installed package) travel by name and are imported there; the others (`__main__`, lambdas,
  closures, a problem file loaded by spec) travel by value.

Either way the worker compares the fingerprint (`assay.fingerprint`) of the problem it got with
the caller's and refuses the task, saying what differs, when they are not the same: a spec that
builds another problem than the caller's, or a worker whose imported code or libraries differ
from the caller's. The code of functions that travelled by value is the caller's own, so it is
not compared (where its source lives differs between the processes).
"""

from __future__ import annotations

import inspect
import pickle
import sys
import types
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

from assay.executors import load_cached
from assay.fingerprint import fingerprint_differences, problem_fingerprint, x64_hint
from assay.problem import DesignProblem

__all__ = ["ProblemSource", "ProblemSpec", "TaskProblem", "check_problem_spec"]

ProblemSpec = tuple[str, Mapping[str, Any]]
"""`(spec, options)` as `assay.cases.load_problem(spec, **options)` takes them: how a remote
executor's workers can load the problem themselves instead of receiving it."""

_BY_VALUE = "sent by value"
"""What a code entry of a fingerprint is replaced by when the function travelled by value."""


def check_problem_spec(problem_spec: Any) -> ProblemSpec | None:
    """`None`, `"spec"` or `("spec", {options})`, normalized; a file spec's path made absolute.

    Example:
        >>> check_problem_spec("toy")
        ('toy', {})
        >>> check_problem_spec(("agv", {"variant": "paper"}))
        ('agv', {'variant': 'paper'})
    """
    if problem_spec is None:
        return None
    if isinstance(problem_spec, str):
        problem_spec = (problem_spec, {})
    if (
        not isinstance(problem_spec, tuple | list)
        or len(problem_spec) != 2
        or not isinstance(problem_spec[0], str)
        or not isinstance(problem_spec[1], Mapping)
    ):
        raise ValueError(
            "problem_spec must be a spec string or (spec, options), e.g. ('agv', {}) or "
            f"('path/to/file.py:factory', {{'option': 1}}), got {problem_spec!r}"
        )
    spec, options = problem_spec
    path, separator, name = spec.rpartition(":")
    if separator and path.endswith(".py"):
        spec = f"{Path(path).resolve()}:{name}"
    return spec, dict(options)


class ProblemSource(Protocol):
    """What a task holds to find its problem: `problem(context)` in the process it runs in."""

    def problem(self, context: dict[str, Any]) -> DesignProblem:
        """The problem, as the task simulates it (`context`: the worker's cache)."""
        ...


class TaskProblem:
    """The caller's problem for tasks: itself in this process, its spec or a pickle elsewhere.

    Args:
        problem: the problem the tasks simulate.
        spec: `(spec, options)` that loads it (see `check_problem_spec`), or `None`: a task
            that leaves this process carries the problem, pickled by cloudpickle.
        frozen: names the tasks freeze in the problem the spec loads (a sensitivity study's
            nominal values); `problem` has them frozen already.

    Example:
        >>> source = TaskProblem(toy_problem)
        >>> source.problem({}) is toy_problem
        True
        >>> import pickle
        >>> copy = pickle.loads(pickle.dumps(source)).problem({})
        >>> copy is toy_problem, copy.varying
        (False, ['a', 'b'])
    """

    def __init__(
        self,
        problem: DesignProblem,
        spec: ProblemSpec | None = None,
        frozen: Mapping[str, Any] | None = None,
    ) -> None:
        self._problem = problem
        self.spec = check_problem_spec(spec)
        self.frozen = dict(frozen or {})
        self.fingerprint = problem_fingerprint(problem)
        self._payload: bytes | None = None

    def __repr__(self) -> str:
        return f"TaskProblem({self._problem.name!r}, spec={self.spec!r})"

    def problem(self, context: dict[str, Any]) -> DesignProblem:
        """The caller's problem itself (the task runs in the caller's process)."""
        return self._problem

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # Leaving this process: what travels instead of the problem object.
        if self.spec is not None:
            return _SpecProblem, (self.spec, self.frozen, self.fingerprint)
        return _PickledProblem, (self._pickled(), self.fingerprint, _by_reference(self._problem))

    def _pickled(self) -> bytes:
        """The problem by cloudpickle, made once for all the tasks that carry it."""
        if self._payload is None:
            try:
                import cloudpickle
            except ImportError:
                raise ValueError(
                    "sending a problem built in memory to workers needs cloudpickle: install "
                    "it (pip install 'assay[ray]' or 'assay[dask]'), or pass problem_spec=(spec,"
                    " options) so that the workers load the problem themselves"
                ) from None
            registered = set(cloudpickle.list_registry_pickle_by_value())
            modules = [m for m in _modules_by_value(self._problem) if m.__name__ not in registered]
            for module in modules:
                cloudpickle.register_pickle_by_value(module)
            try:
                self._payload = cloudpickle.dumps(self._problem)
            except Exception as error:
                raise ValueError(
                    f"the problem {self._problem.name!r} cannot be pickled to send it to the "
                    f"workers ({type(error).__name__}: {error}); pass problem_spec=(spec, "
                    "options) so that the workers load it themselves"
                ) from error
            finally:
                for module in modules:
                    cloudpickle.unregister_pickle_by_value(module)
        return self._payload


class _SpecProblem:
    """A task's problem on a worker, loaded from the caller's spec (see `TaskProblem`)."""

    def __init__(
        self, spec: ProblemSpec, frozen: Mapping[str, Any], fingerprint: Mapping[str, Any]
    ) -> None:
        self.spec, self.frozen, self.fingerprint = spec, frozen, fingerprint

    def problem(self, context: dict[str, Any]) -> DesignProblem:
        """The spec's problem with `frozen` frozen, loaded once per worker `context`; checked
        on every task against the caller's fingerprint."""
        spec, options = self.spec
        problems = context.setdefault("frozen problems", {})
        name = repr((spec, sorted(options.items()), sorted(self.frozen.items())))
        if name not in problems:
            loaded = load_cached(context, spec, options)
            problems[name] = loaded.freeze(**self.frozen) if self.frozen else loaded
        problem = problems[name]
        found = problem_fingerprint(problem)
        if found["digest"] != self.fingerprint["digest"]:
            differences = fingerprint_differences(
                self.fingerprint, found, "the caller's problem", "the worker's problem"
            )
            raise ValueError(
                f"problem_spec {self.spec!r} loads a problem that differs from the one given: "
                f"{'; '.join(differences)}. The workers certify the problem the spec loads, so "
                "it must build exactly the problem passed in: pass the problem "
                f"assay.cases.load_problem({spec!r}, **{dict(options)!r}) itself, make the "
                "spec build this one, or pass no problem_spec (the problem is then sent to "
                f"the workers as it is).{x64_hint(differences)}"
            )
        return problem


class _PickledProblem:
    """A task's problem on a worker, sent by the caller by cloudpickle (see `TaskProblem`)."""

    def __init__(
        self, payload: bytes, fingerprint: Mapping[str, Any], by_reference: Mapping[str, Any]
    ) -> None:
        self.payload, self.fingerprint, self.by_reference = payload, fingerprint, by_reference

    def problem(self, context: dict[str, Any]) -> DesignProblem:
        """The caller's problem, unpickled and checked once per worker `context`."""
        problems = context.setdefault("sent problems", {})
        digest = self.fingerprint["digest"]
        if digest not in problems:
            try:
                problem = pickle.loads(self.payload)
            except Exception as error:
                raise ValueError(
                    f"a worker could not unpickle the problem sent to it ({type(error).__name__}:"
                    f" {error}): a module its functions come from is missing there or differs. "
                    "Install the same code on the workers as here (assay, your packages), or "
                    "pass problem_spec=(spec, options) so that they load the problem themselves"
                ) from None
            expected = _comparable(self.fingerprint, self.by_reference)
            found = _comparable(problem_fingerprint(problem), self.by_reference)
            if expected != found:
                differences = fingerprint_differences(
                    expected, found, "the caller's problem", "the worker's copy"
                )
                raise ValueError(
                    "the problem sent to a worker is not the caller's there: "
                    f"{'; '.join(differences)}. A worker imports the modules that the "
                    "problem's functions come from by name (assay's cases, installed packages) "
                    "and uses its own libraries: install the same versions on every worker as "
                    f"here.{x64_hint(differences)}"
                )
            problems[digest] = problem
        return problems[digest]


# --- what travels by value ----------------------------------------------------------------------


def _functions(problem: DesignProblem) -> dict[str, Any]:
    """The problem's functions by their place in the fingerprint's `code` part."""
    return {
        "simulate": problem.simulate,
        "cost": problem.cost,
        "metrics": dict(problem.metrics or {}),
        "sampler": problem.sampler,
        "constraints": problem.constraints,
    }


def _by_reference(problem: DesignProblem) -> dict[str, Any]:
    """For each function of the problem, whether cloudpickle sends it by name (a module-level
    function of a module the workers import), in the layout of the fingerprint's `code`."""
    layout: dict[str, Any] = {}
    for role, function in _functions(problem).items():
        if isinstance(function, dict):
            layout[role] = {name: _travels_by_name(f) for name, f in function.items()}
        else:
            layout[role] = function is not None and _travels_by_name(function)
    return layout


def _travels_by_name(function: Any) -> bool:
    """Whether cloudpickle pickles `function` as a reference to its module's attribute."""
    if not isinstance(function, types.FunctionType):
        return False  # a partial, a jitted function, a callable object: by value, or unknown
    module = sys.modules.get(function.__module__ or "")
    if module is None or module.__name__ == "__main__" or not _importable(module):
        return False
    found: Any = module
    for part in function.__qualname__.split("."):
        found = getattr(found, part, None)
    return found is function


def _importable(module: types.ModuleType) -> bool:
    """Whether another process finds `module` by its name (not one loaded from a file by hand,
    as `assay.cases.load_problem` loads a `file.py:factory` spec)."""
    top = module.__name__.partition(".")[0]
    if top in sys.builtin_module_names:
        return True
    # What `import top` would find, apart from `sys.modules` (which holds a module loaded by
    # hand under its name too).
    for finder in sys.meta_path:
        find_spec = getattr(finder, "find_spec", None)
        if find_spec is not None and find_spec(top, None) is not None:
            return True
    return False


def _modules_by_value(problem: DesignProblem) -> list[types.ModuleType]:
    """The modules of the problem's functions that another process cannot import by name:
    cloudpickle is told to send their functions by value."""
    modules: dict[str, types.ModuleType] = {}
    for function in _functions(problem).values():
        for each in function.values() if isinstance(function, dict) else [function]:
            module = inspect.getmodule(each) if each is not None else None
            if module is not None and module.__name__ != "__main__" and not _importable(module):
                modules[module.__name__] = module
    return list(modules.values())


def _comparable(fingerprint: Mapping[str, Any], by_reference: Mapping[str, Any]) -> dict[str, Any]:
    """The fingerprint's parts with the code of each function sent by value left out."""
    parts = dict(fingerprint["parts"])
    code = dict(parts.get("code") or {})
    for role, sent_by_name in by_reference.items():
        if isinstance(sent_by_name, dict):
            code[role] = {
                name: identity if sent_by_name.get(name) else _BY_VALUE
                for name, identity in (code.get(role) or {}).items()
            }
        elif not sent_by_name and code.get(role) is not None:
            code[role] = _BY_VALUE
    parts["code"] = code
    return parts
