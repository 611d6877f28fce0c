"""What a case is: a factory of design problems, and what the commands need to know besides it.

`Case` and `SensitivityStudy` are re-exported by `assay.cases`; import them from there.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from assay.problem import DesignProblem

__all__ = ["Case", "SensitivityStudy"]

_STUDY_FORM = 'SensitivityStudy(vary=["name", ...], nominal={"name": value, ...})'


@dataclasses.dataclass(frozen=True)
class SensitivityStudy:
    """A case's sensitivity study: the exogenous names whose change the slopes are over, and the
    values at which every other name is held.

    Attributes:
        vary: the varied exogenous names, at least one (a list is kept as a tuple).
        nominal: name -> the value at which a name that is not varied is held
            (`DesignProblem.freeze`); leave it empty when every name varies.

    Example:
        >>> study = SensitivityStudy(vary=["wind"], nominal={"mass": 0.5})
        >>> study.vary, dict(study.nominal)
        (('wind',), {'mass': 0.5})
    """

    vary: Sequence[str]
    nominal: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        vary = self.vary
        names_ok = isinstance(vary, list | tuple) and bool(vary)
        if not names_ok or not all(isinstance(name, str) and name for name in vary):
            raise ValueError(
                f"a sensitivity study's vary must be a non-empty list of exogenous names, got "
                f"{vary!r}; write {_STUDY_FORM}"
            )
        if not isinstance(self.nominal, Mapping):
            raise ValueError(
                f"a sensitivity study's nominal must map exogenous names to values, got "
                f"{self.nominal!r}; write {_STUDY_FORM}"
            )
        object.__setattr__(self, "vary", tuple(vary))


@dataclasses.dataclass(frozen=True)
class Case:
    """A design problem's factory and what the commands and the pipeline need besides it.

    A built-in case module, and any problem file, defines one `CASE = Case(...)`; the commands
    find it with `assay.cases.load_case`. Everything but the factory is optional.

    Attributes:
        factory: `factory(**options) -> DesignProblem`; the case's options (`--variant`,
            `--option NAME=VALUE`, a run.toml's [options]) are its keyword arguments.
        description: one line for `assay cases`.
        certify_metric: the metric `assay run`, `assay certify` and `assay sensitivity`
            certify when none is given, e.g. `"max_estimation_error"`; `None` certifies the
            cost (`assay.cases.certified_metric` applies the rule).
        sensitivity: the study `assay run` adds on the optimized design and `assay
            sensitivity` runs without `--vary`.
        figures: `figures(problem, designs, key, **options) -> {file name: Figure}`, the
            case's own figures of a run; it gets the case options it names.
        run_figure: `run_figure(problem, design, exogenous, **options) -> Figure`, one run
            (its draws, without a batch axis) drawn as a figure, for each worst run of a
            certificate (`assay.run_figures.write_worst_runs`); it gets the case options it names.
        design_names: a name per scalar design entry, in flat order, for the problems the
            factory builds (`DesignProblem.design_names`): reports, summaries, design.json and
            printed designs use them. A factory that names its entries itself must give the
            same names; `None` leaves the naming to the factory.
        signals: `signals(trace) -> {name: array over time}`, the signals of one run that an
            STL requirement given on the command line reads (`--spec`, `RunConfig.spec`;
            `assay.stl.Requirement`); `None`: the case takes no requirement.
        dt: the time step of the signals, in the time units of a requirement's intervals
            (given with `signals`, and only with it).

    Example:
        >>> from assay.cases import toy
        >>> case = Case(toy.problem, certify_metric="peak", design_names=["gain"])
        >>> case.certify_metric, case.design_names, case.sensitivity is None
        ('peak', ('gain',), True)
    """

    factory: Callable[..., DesignProblem]
    _: dataclasses.KW_ONLY
    description: str = ""
    certify_metric: str | None = None
    sensitivity: SensitivityStudy | None = None
    figures: Callable[..., Mapping[str, Any]] | None = None
    run_figure: Callable[..., Any] | None = None
    design_names: Sequence[str] | None = None
    signals: Callable[[Any], Mapping[str, Any]] | None = None
    dt: float | None = None

    def __post_init__(self) -> None:
        if not callable(self.factory):
            raise ValueError(
                f"Case's factory must be a function options -> DesignProblem, got "
                f"{type(self.factory).__name__}"
            )
        if not isinstance(self.description, str):
            raise ValueError(f"Case's description must be text, got {self.description!r}")
        metric = self.certify_metric
        if metric is not None and not (isinstance(metric, str) and metric):
            raise ValueError(
                f"Case's certify_metric must be the name of one of the problem's metrics (a "
                f"non-empty string) or None, got {metric!r}"
            )
        if self.sensitivity is not None and not isinstance(self.sensitivity, SensitivityStudy):
            raise ValueError(
                f"Case's sensitivity must be a SensitivityStudy or None, got "
                f"{self.sensitivity!r}; write sensitivity={_STUDY_FORM}"
            )
        for name in ("figures", "run_figure"):
            hook = getattr(self, name)
            if hook is not None and not callable(hook):
                raise ValueError(f"Case's {name} must be a function, got {type(hook).__name__}")
        if self.design_names is not None:
            names = self.design_names
            if isinstance(names, str) or not all(isinstance(n, str) and n for n in names):
                raise ValueError(
                    f"Case's design_names must be a list of non-empty names, one per scalar "
                    f"design entry, got {names!r}"
                )
            if len(set(names)) != len(names):
                raise ValueError(f"Case's design_names must be distinct, got {list(names)!r}")
            object.__setattr__(self, "design_names", tuple(names))
        if self.signals is not None and not callable(self.signals):
            raise ValueError(
                "Case's signals must be a function trace -> {name: array over time}, got "
                f"{type(self.signals).__name__}"
            )
        if (self.signals is None) != (self.dt is None):
            raise ValueError(
                "Case's signals and dt go together: give both (the signals of a run and their "
                f"time step) or neither, got signals={self.signals!r} and dt={self.dt!r}"
            )

    def requirement(self, text: str, problem: DesignProblem) -> DesignProblem:
        """`problem` with the metric "requirement": the violation of the STL `text` on this
        case's signals (replacing a "requirement" metric the factory made).

        Raises:
            ValueError: the case declares no signals, or the requirement does not parse or
                does not fit the case's runs (an unknown signal, a window past the horizon).

        Example:
            >>> from assay.cases import agv
            >>> p = agv.CASE.requirement("G(clearance > 0.1)", agv.problem())
            >>> "requirement" in p.metric_functions
            True
        """
        from assay.stl import Requirement

        if self.signals is None or self.dt is None:
            raise ValueError(
                "this case declares no signals for a requirement to read: give its Case "
                "signals=function(trace) -> {name: array over time} and dt=the time step"
            )
        requirement = Requirement(text, self.signals, self.dt)
        return problem.with_metrics(requirement=requirement.violation)

    def named(self, problem: DesignProblem) -> DesignProblem:
        """`problem` with this case's `design_names` (unchanged where the case names none).

        Raises:
            ValueError: the problem names its entries otherwise, or has another number of
                entries than `design_names` names.

        Example:
            >>> from assay.cases import toy
            >>> Case(toy.problem, design_names=["gain"]).named(toy.problem()).entry_names
            ('gain',)
        """
        names = self.design_names
        if names is None or problem.design_names == names:
            return problem
        if problem.design_names is not None:
            raise ValueError(
                f"the factory's problem names its design entries {list(problem.design_names)} "
                f"but the Case's design_names are {list(names)}; name them in one place (the "
                "Case's design_names, or the problem's)"
            )
        return dataclasses.replace(problem, design_names=tuple(names))
