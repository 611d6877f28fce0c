"""The `assay` command's parsed arguments read as the library's values.

Each function takes what `argparse` parsed (`args`, or one option's text) and returns what the
library takes: the case's options and problem, the executor, the optimizer's settings, a run's
`RunConfig`, the seeds of a sweep and the parents of a coverage study. Bad input raises
`UsageError`, which the command reports in one line with exit status 2.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

__all__ = [
    "FIT_COMMANDS",
    "FIT_OPTIONS",
    "OPTIMIZE_SETTINGS",
    "RUN_SETTINGS",
    "UsageError",
    "executor",
    "fit_settings",
    "optimize_settings",
    "option_value",
    "parents",
    "problem_of",
    "problem_options",
    "run_config",
    "seeds",
]


class UsageError(ValueError):
    """Bad input on the command line: reported in one line, exit status 2."""


def executor(args: argparse.Namespace) -> Any:
    """The executor the command line asks for: None (this process), a Ray or a Dask executor.

    Example:
        >>> executor(argparse.Namespace(executor="local", address=None)) is None
        True
    """
    choice = getattr(args, "executor", "local")
    if choice == "local":
        if getattr(args, "address", None):
            raise UsageError("--address needs --executor ray or --executor dask")
        return None
    if choice == "dask":
        from assay.executors import DaskExecutor

        return DaskExecutor(args.address)
    from assay.executors import RayExecutor

    return RayExecutor(address=args.address)


def problem_options(args: argparse.Namespace) -> dict[str, Any]:
    """The case's factory options: every `--option NAME=VALUE`, then `--variant`.

    Example:
        >>> problem_options(argparse.Namespace(option=["network-key=18"], variant="paper"))
        {'network_key': 18, 'variant': 'paper'}
    """
    options = {}
    for item in getattr(args, "option", None) or []:
        name, equals, text = item.partition("=")
        name = name.strip().replace("-", "_")
        if not equals or not name.isidentifier():
            raise UsageError(f"--option takes NAME=VALUE (e.g. network_key=18), got {item!r}")
        options[name] = option_value(text.strip())
    if getattr(args, "variant", None):
        options["variant"] = args.variant
    return options


def option_value(text: str) -> Any:
    """A TOML value (18, 0.5, true, "a b") as in a run.toml's [options]; other text as a string.

    Example:
        >>> option_value("0.5"), option_value("true"), option_value("paper")
        (0.5, True, 'paper')
    """
    import tomllib

    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        return text


def problem_of(args: argparse.Namespace) -> Any:
    """The case's problem, with the metric "requirement" of `--spec` where one is given.

    Example:
        >>> problem_of(argparse.Namespace(case="toy", option=None, variant=None, spec=None)).name
        'toy'
    """
    from assay.cases import load_case, load_problem

    problem = load_problem(args.case, **problem_options(args))
    spec = getattr(args, "spec", None)
    if spec is None:
        return problem
    try:
        return load_case(args.case).requirement(spec, problem)
    except ValueError as error:
        raise UsageError(f"--spec: {error}") from None


FIT_COMMANDS = ("certify", "sensitivity", "fit-gev", "coverage")
"""The commands that fit a GEV, whose options `FIT_OPTIONS` name."""

FIT_OPTIONS = {"fit": "method", "content": "level", "confidence": "level"}
"""The settings of the `FIT_COMMANDS` whose option is not named after their `RunConfig` field,
with the option's name: `--method` is the fit's, `--level` both content and confidence."""


def fit_settings(args: argparse.Namespace, names: Sequence[str]) -> dict[str, Any]:
    """The settings `names` (by `RunConfig` field) of a command of `FIT_COMMANDS`, each read
    from its option (`FIT_OPTIONS`, else the option of the field's name).

    Example:
        >>> args = argparse.Namespace(method="bayes", level=0.9, seed=3)
        >>> fit_settings(args, ("fit", "content", "confidence", "seed"))
        {'fit': 'bayes', 'content': 0.9, 'confidence': 0.9, 'seed': 3}
    """
    return {name: getattr(args, FIT_OPTIONS.get(name, name)) for name in names}


OPTIMIZE_SETTINGS = (
    "samples",
    "risk",
    "variance_weight",
    "method",
    "gradient",
    "max_iterations",
    "starts",
)
"""The optimizer's settings that `optimize` and `sweep` take as options, by `RunConfig` name
(the keywords of `assay.optimize` and `assay.sweep.sweep` too)."""


def optimize_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The optimizer's settings of `optimize` and `sweep` (`OPTIMIZE_SETTINGS`).

    Example:
        >>> given = dict.fromkeys(OPTIMIZE_SETTINGS, None) | {"samples": 64}
        >>> optimize_settings(argparse.Namespace(**given))["samples"]
        64
    """
    return {name: getattr(args, name) for name in OPTIMIZE_SETTINGS}


RUN_SETTINGS = (
    "samples",
    "variance_weight",
    "risk",
    "method",
    "gradient",
    "seed",
    "max_iterations",
    "starts",
    "candidates",
    "metric",
    "blocks",
    "block_size",
    "holdout",
    "precision",
    "fit",
    "threshold",
    "spec",
    "challenge",
    "falsify",
)
"""The `RunConfig` fields that `run` and `ablate` take as options. Their parsers default them to
None, so that a setting given on the command line is told apart from one left out: left out, it
comes from `--config` or else `RunConfig`'s default."""


def run_config(args: argparse.Namespace) -> Any:
    """The run's configuration: `--config` (or the defaults) with the settings given here.

    Example:
        >>> given = dict.fromkeys(RUN_SETTINGS) | {"samples": 64}
        >>> args = argparse.Namespace(case="toy", config=None, option=None, variant=None, **given)
        >>> run_config(args).samples
        64
    """
    import dataclasses

    from assay.run_config import RunConfig

    given = {name: getattr(args, name) for name in RUN_SETTINGS}
    given = {name: value for name, value in given.items() if value is not None}
    # --risk and --variance-weight each replace the objective of --config (both: an error).
    if "risk" in given:
        given.setdefault("variance_weight", None)
    elif "variance_weight" in given:
        given["risk"] = None
    if args.config:
        if args.case is not None:
            raise UsageError("give a case or --config, not both (the file names its case)")
        if problem_options(args):
            raise UsageError("--config takes the case's options from its [options] table")
        return dataclasses.replace(RunConfig.from_toml(args.config), **given)
    if args.case is None:
        raise UsageError("give a case (e.g. `assay run agv`) or --config FILE")
    return RunConfig(case=args.case, options=problem_options(args), **given)


def parents(text: str | None, known: Sequence[str]) -> list[str]:
    """The parents `--parents` names (all known ones when it is not given).

    Example:
        >>> parents(" gev0 , normal,", ["normal", "gev0", "uniform"])
        ['gev0', 'normal']
    """
    if not text:
        return sorted(known)
    named = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in dict.fromkeys(named) if name not in known]
    if unknown or not named:
        found = f"unknown parent(s) {unknown}" if unknown else "no parent named"
        raise UsageError(f"--parents: {found}; the known parents are {sorted(known)}")
    repeated = sorted({name for name in named if named.count(name) > 1})
    if repeated:
        raise UsageError(f"--parents names {repeated} more than once; give each parent once")
    return named


def seeds(text: str) -> list[int]:
    """The seeds `--seeds` names: a range `0..9` (both ends included) or a list `1,5,7`.

    Example:
        >>> seeds("3..5"), seeds("1,5,7")
        ([3, 4, 5], [1, 5, 7])
    """
    try:
        if ".." in text:
            first, last = (int(part) for part in text.split(".."))
            return list(range(first, last + 1))
        return [int(part) for part in text.split(",")]
    except ValueError:
        raise UsageError(
            f"--seeds takes a range like 0..9 or a list like 1,5,7, got {text!r}"
        ) from None
