"""The settings of a run and of every command, each checked by one rule, before any work.

`check_settings` checks settings by their `RunConfig` names: each value against what it allows
and, given the problem, the metric, the risk and the method against it; `RunConfig` checks all of
its own with it, and the command line the settings of its other commands. `check_output` checks
that a folder or file can be written, writing nothing. A setting that is not allowed raises
`SettingError`, a `ValueError` that names the setting and what it allows.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from assay import _keys
from assay.certify.fit_methods import FIT_METHODS
from assay.objective import GRADIENTS
from assay.optimize.choice import CONSTRAINED_METHODS, METHODS
from assay.problem import DesignProblem
from assay.risk import Risk, from_variance_weight, parse_risk

__all__ = ["SettingError", "allowed", "check_output", "check_settings"]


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
    "challenge": (
        lambda v: isinstance(v, bool),
        "true or false (search for runs above the optimized design's end point)",
    ),
    "falsify": (
        lambda v: v is None or _number(v),
        "a finite threshold of the certified metric (left out: no failure study)",
    ),
}


def allowed(setting: str) -> str:
    """What a setting allows: the phrase after "must be" in its `SettingError`.

    Example:
        >>> allowed("block_size")
        'an integer >= 1 (simulations per block)'
    """
    if setting not in _SETTINGS:
        raise ValueError(f"unknown setting {setting!r}; known: {sorted(_SETTINGS)}")
    return _SETTINGS[setting][1]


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
        allows, phrase = _SETTINGS[name]
        if not allows(value):
            raise SettingError(name, value, phrase)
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
            raise SettingError("risk", settings["risk"], allowed("risk"), str(error)) from None
    metric = settings.get("metric")
    if metric is not None and metric not in problem.metric_functions:
        raise SettingError(
            "metric", metric, f"a metric of {problem.name}: {sorted(problem.metric_functions)}"
        )
    if settings.get("falsify") is not None and problem.sampler is not None:
        raise SettingError(
            "falsify",
            settings["falsify"],
            "left out for this problem",
            f"{problem.name} draws its exogenous names jointly (a sampler), and a failure search "
            "needs each name's own law",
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
        raise SettingError("risk", text, allowed("risk"), str(error)) from None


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
    wanted = f"a {kind} assay can create or write"
    if kind == "folder" and path.exists() and not path.is_dir():
        raise SettingError(setting, str(path), wanted, "it is a file")
    if kind == "file" and path.is_dir():
        raise SettingError(setting, str(path), wanted, "it is a folder")
    nearest = path.absolute() if kind == "folder" else path.absolute().parent
    while not nearest.exists():
        nearest = nearest.parent
    if not nearest.is_dir():
        raise SettingError(setting, str(path), wanted, f"{nearest} is a file")
    if not os.access(nearest, os.W_OK | os.X_OK):
        raise SettingError(setting, str(path), wanted, f"{nearest} is not writable")
    if kind == "file" and path.exists() and not os.access(path, os.W_OK):
        raise SettingError(setting, str(path), wanted, "it is not writable")
    return path
