"""The `assay` command: optimize, certify and report on built-in cases or your own problems."""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import json
import logging
import os
import signal
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

logger = logging.getLogger("assay")


class UsageError(ValueError):
    """Bad input on the command line: reported in one line, exit status 2."""


_NO_LIBRARY_REDUCTIONS = "--xla_cpu_experimental_ynn_fusion_type="
"""Keep XLA:CPU from handing small reductions to YNNPACK (jaxlib 0.10): under `vmap` each
`jnp.sum` over a 3-vector became a library call outside the fused loops, and 1,000,000 AGV
simulations ran 1.3x slower in float64 and 2.5x slower in float32 with it. Added only for the
jaxlib versions this was measured on, since XLA stops at a flag it does not know."""
_NO_LIBRARY_REDUCTIONS_JAXLIB = ("0.10.",)


def _configure_jax() -> None:
    """Use every core as a JAX host device and float64 numerics, before JAX starts a backend.

    Set `XLA_FLAGS` yourself to override the device count; a `XLA_FLAGS` that names
    `xla_cpu_experimental_ynn_fusion_type` keeps its own choice of library fusions.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        count = os.cpu_count() or 1
        flags = f"{flags} --xla_force_host_platform_device_count={count}"
    jaxlib = importlib.metadata.version("jaxlib")
    if "xla_cpu_experimental_ynn_fusion_type" not in flags and jaxlib.startswith(
        _NO_LIBRARY_REDUCTIONS_JAXLIB
    ):
        flags = f"{flags} {_NO_LIBRARY_REDUCTIONS}"
    os.environ["XLA_FLAGS"] = flags.strip()
    import jax

    jax.config.update("jax_enable_x64", True)


def _configure_logging(quiet: bool) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    root = logging.getLogger("assay")
    root.handlers[:] = [handler]
    root.setLevel(logging.WARNING if quiet else logging.INFO)


def table(rows: Sequence[Sequence[Any]], header: Sequence[str] | None = None) -> str:
    """A plain text table with aligned columns."""

    def cell(value: Any) -> str:
        if isinstance(value, float):
            return f"{value:.6g}"
        return str(value)

    lines = [[cell(v) for v in row] for row in ([header] if header else []) + list(rows)]
    widths = [max(len(line[i]) for line in lines) for i in range(len(lines[0]))]
    text = ["  ".join(v.ljust(w) for v, w in zip(line, widths, strict=True)) for line in lines]
    if header:
        text.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(line.rstrip() for line in text)


# --- commands ------------------------------------------------------------------------------------


BATTERY_NAMES = ("quick", "full", "pot")
"""The names of `assay.certify.coverage.BATTERIES` (kept here so that the parser does not
import the statistics; a test checks that they agree)."""


def _executor(args: argparse.Namespace):
    """The executor the command line asks for: None (this process), a Ray or a Dask executor."""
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


def _add_executor_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--executor",
        choices=("local", "ray", "dask"),
        default="local",
        help="where simulations run: this process (local), a Ray or a Dask cluster",
    )
    parser.add_argument(
        "--address",
        help=(
            "the cluster: for Ray auto or ray://host:port, for Dask the scheduler's "
            "tcp://host:port; default: a local instance for the run"
        ),
    )


def _problem_options(args: argparse.Namespace) -> dict[str, Any]:
    """The case's factory options: every `--option NAME=VALUE`, then `--variant`."""
    options = {}
    for item in getattr(args, "option", None) or []:
        name, equals, text = item.partition("=")
        name = name.strip().replace("-", "_")
        if not equals or not name.isidentifier():
            raise UsageError(f"--option takes NAME=VALUE (e.g. network_key=18), got {item!r}")
        options[name] = _option_value(text.strip())
    if getattr(args, "variant", None):
        options["variant"] = args.variant
    return options


def _option_value(text: str) -> Any:
    """A TOML value (18, 0.5, true, "a b") as in a run.toml's [options]; other text as a string."""
    import tomllib

    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        return text


def _load(args: argparse.Namespace):
    """The case's problem, with the metric "requirement" of `--spec` where one is given."""
    from assay.cases import load_case, load_problem

    problem = load_problem(args.case, **_problem_options(args))
    spec = getattr(args, "spec", None)
    if spec is None:
        return problem
    try:
        return load_case(args.case).requirement(spec, problem)
    except ValueError as error:
        raise UsageError(f"--spec: {error}") from None


def command_cases(args: argparse.Namespace) -> int:
    from assay.cases import CASES, load_case

    rows = [(name, load_case(name).description) for name in sorted(CASES)]
    print(table(rows, ("case", "what")))
    return 0


def _optimize_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The optimizer's settings of `optimize` and `sweep`, by `RunConfig` field name."""
    names = ("samples", "variance_weight", "risk", "method", "gradient", "max_iterations", "starts")
    return {name: getattr(args, name) for name in names}


def command_optimize(args: argparse.Namespace) -> int:
    from assay._keys import optimization_key
    from assay.optimize import Status, optimize
    from assay.pipeline import check_output, check_settings
    from assay.runs import write_optimization

    check_settings(**_optimize_settings(args), seed=args.seed)
    problem = _load(args)
    check_settings(problem, method=args.method, risk=args.risk)
    out = check_output(args.out)
    result = optimize(
        problem,
        key=optimization_key(args.seed),
        samples=args.samples,
        risk=args.risk,
        variance_weight=args.variance_weight,
        method=args.method,
        gradient=args.gradient,
        max_iterations=args.max_iterations,
        starts=args.starts,
        checkpoint=out / "optimize-checkpoint.npz",
    )
    write_optimization(out, problem, result, args.case, _problem_options(args))
    print(table(_objective_rows(result), ("", "initial", "optimized")))
    print(
        f"{result.status} after {result.iterations} iterations ({result.evaluations} evaluations) "
        f"in {result.run_time:.2f} s, {result.compile_time:.2f} s of it compiling"
    )
    if result.status is Status.INTERRUPTED:
        print(f"interrupted: run the same command again to resume from {out}")
        return 130
    _print_design(problem, problem.design, result.design, out)
    print(f"wrote {out}/design.json, history.csv, optimize.json")
    return 0


def _objective_rows(result: Any) -> list[tuple[Any, ...]]:
    """The objective, the cost's mean and variance and each other risk term, initial and
    optimized; for a risk with a tail, the objective and each term on the held-out set too."""
    rows: list[tuple[Any, ...]] = [
        (f"objective: {result.risk}", result.initial_objective, result.objective),
        ("mean cost", result.initial_mean, result.mean),
        ("variance", result.initial_variance, result.variance),
    ]
    for name, value in result.terms.items():
        if name not in ("mean", "variance"):
            rows.append((name, result.initial_terms[name], value))
    if result.held_out is not None:
        initial, optimized = result.held_out["initial"], result.held_out["optimized"]
        rows.extend((f"{name}, held out", initial[name], optimized[name]) for name in optimized)
    return rows


_DESIGN_ROWS_SHOWN = 20
"""The design entries `optimize` and `run` list; a larger design (a planner's weights) is in
its design.json, and the entries that ended at a bound are named whatever their number."""


def _print_design(problem: Any, initial: Any, optimized: Any, out: Path) -> None:
    """The design by its entries' names, initial and optimized, flagging those at a bound."""
    from assay.progress import DESIGN_HEADER, bound_note, design_rows

    rows = design_rows(problem, initial, optimized)
    print(table(rows[:_DESIGN_ROWS_SHOWN], DESIGN_HEADER))
    if len(rows) > _DESIGN_ROWS_SHOWN:
        print(f"... and {len(rows) - _DESIGN_ROWS_SHOWN} more entries, all in {out}/design.json")
    note = bound_note(problem, optimized)
    if note is not None:
        print(note)


_RUN_SETTINGS = (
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
)
"""The `RunConfig` fields that `run` and `ablate` take as options. Their parsers default them to
None, so that a setting given on the command line is told apart from one left out: left out, it
comes from `--config` or else `RunConfig`'s default."""


def _run_config(args: argparse.Namespace):
    """The run's configuration: `--config` (or the defaults) with the settings given here."""
    import dataclasses

    from assay.pipeline import RunConfig

    given = {name: getattr(args, name) for name in _RUN_SETTINGS}
    given = {name: value for name, value in given.items() if value is not None}
    # --risk and --variance-weight each replace the objective of --config (both: an error).
    if "risk" in given:
        given.setdefault("variance_weight", None)
    elif "variance_weight" in given:
        given["risk"] = None
    if args.config:
        if args.case is not None:
            raise UsageError("give a case or --config, not both (the file names its case)")
        if _problem_options(args):
            raise UsageError("--config takes the case's options from its [options] table")
        return dataclasses.replace(RunConfig.from_toml(args.config), **given)
    if args.case is None:
        raise UsageError("give a case (e.g. `assay run agv`) or --config FILE")
    return RunConfig(case=args.case, options=_problem_options(args), **given)


def command_run(args: argparse.Namespace) -> int:
    from assay.pipeline import run
    from assay.progress import simulation_progress
    from assay.runs import load_design

    config = _run_config(args)
    out = Path(args.out or f"runs/{Path(config.case.split(':')[0]).stem}")
    problem = config.validate(out)  # before a cluster starts; `run` checks again, at no cost
    executor = _executor(args)
    try:
        if executor is None:
            summary = run(config, out, progress=simulation_progress(args.quiet))
        else:
            with executor:
                summary = run(
                    config, out, progress=simulation_progress(args.quiet), executor=executor
                )
    except KeyboardInterrupt:
        print(
            f"interrupted; what was done is saved in {out}/. Resume with: "
            f"assay run --config {out}/config.toml --out {out}",
            file=sys.stderr,
        )
        return 130
    initial, optimized = summary["initial"], summary["optimized"]
    metric = summary["metric"]
    print(
        table(
            [
                ("mean cost", initial["mean"], optimized["mean"]),
                ("variance of cost", initial["variance"], optimized["variance"]),
                (f"97% bound on {metric}", initial["bound"], optimized["bound"]),
            ],
            ("", "initial", "optimized"),
        )
    )
    if summary["improvement"] is not None:
        print(f"improvement (initial bound / optimized bound): {summary['improvement']:.2f}x")
    if summary.get("candidates"):
        _print_candidates(summary["candidates"], metric)
    timings = summary["timings"]
    print(
        f"times: compile {timings['compile']:.1f} s, optimize {timings['optimize']:.1f} s "
        f"(compile included), certify {timings['certify']:.1f} s"
    )
    _print_design(problem, problem.design, load_design(out / "design.json", problem), out)
    print(summary["statements"]["optimized"])
    print(f"wrote {out}/")
    return 0


def _print_candidates(candidates: list[dict[str, Any]], metric: str) -> None:
    """The screened candidates of a run, best objective first, the winner marked."""
    first = candidates[0]
    screen = f"screened bound ({first['blocks']} blocks of {first['block_size']})"
    rows = [
        (
            candidate["start"],
            candidate["objective"],
            candidate["mean"],
            candidate["variance"],
            candidate["bound"],
            "winner" if candidate["winner"] else "",
        )
        for candidate in candidates
    ]
    print(f"candidates, by the stated bound on {metric} of a screening certificate each:")
    print(table(rows, ("start", "objective", "mean cost", "variance", screen, "")))


def command_ablate(args: argparse.Namespace) -> int:
    from assay.pipeline import ablate

    config = _run_config(args)
    out = Path(args.out or f"runs/{Path(config.case.split(':')[0]).stem}-ablation")
    config.validate(out)  # before a cluster starts; `ablate` checks again, at no cost
    executor = _executor(args)
    try:
        if executor is None:
            rows = ablate(config, out)
        else:
            with executor:
                rows = ablate(config, out, executor=executor)
    except KeyboardInterrupt:
        print(
            f"interrupted; finished runs are kept in {out}/ablation.json. Resume with the same "
            f"command (--out {out})",
            file=sys.stderr,
        )
        return 130
    print(
        table(
            [
                (r["run"], r["mean"], r["variance"], r["wall_time"], r["evaluations"], r["status"])
                for r in rows
            ],
            ("run", "mean cost", "variance", "wall time (s)", "evaluations", "status"),
        )
    )
    print(f"wrote {out}/ablation.json")
    return 0


def _certify_common(args: argparse.Namespace, kind: str) -> int:
    import dataclasses

    from assay import _keys
    from assay.cases import certified_metric, load_case
    from assay.certify.certificate import certify, sensitivity
    from assay.certify.folders import certificate_folder
    from assay.certify.varied import varied_names
    from assay.pipeline import check_output, check_settings
    from assay.progress import SimulationProgress
    from assay.runs import read_design

    check_settings(
        metric=args.metric,
        blocks=args.blocks,
        block_size=args.block_size,
        holdout=args.holdout,
        threshold=args.threshold,
        precision=args.precision,
        fit=args.method,
        content=args.level,
        confidence=args.level,
        seed=args.seed,
    )
    problem = _load(args)
    check_settings(problem, metric=args.metric)
    asked = args.metric if args.metric is not None or args.spec is None else "requirement"
    metric = certified_metric(args.case, asked, problem)
    design = problem.design
    code_changes: tuple[str, ...] = ()
    if args.design:
        found = read_design(args.design, problem, allow_code_change=args.allow_code_change)
        design, code_changes = found.design, found.code_changes
    chosen = None
    if kind == "sensitivity":
        chosen = varied_names(problem, args.vary or None, load_case(args.case).sensitivity)
    vary = chosen.vary if chosen is not None else None
    # The certificate's folder is made when the first blocks are saved, so a command refused
    # before then leaves nothing behind.
    out = check_output(
        args.out
        or certificate_folder(
            args.command,
            args.case,
            _problem_options(args),
            problem,
            design,
            metric=metric,
            vary=vary,
            seed=args.seed,
            block_size=args.block_size,
            precision=args.precision,
            spec=args.spec,
        )
    )
    # The streams of `assay run` with this seed: the same blocks, and a fit key that is no
    # block's key.
    stream = _keys.sensitivity_key if kind == "sensitivity" else _keys.certification_key
    common = dict(
        progress=None if args.quiet else SimulationProgress(kind),
        executor=_executor(args),
        # A problem with a --spec requirement is sent to remote workers by value.
        problem_spec=(args.case, _problem_options(args)) if args.spec is None else None,
        key=stream(args.seed),
        metric=metric,
        blocks=args.blocks,
        block_size=args.block_size,
        holdout=args.holdout,
        precision=args.precision,
        method=args.method,
        content=args.level,
        confidence=args.level,
        store=out / f"maxima-{kind}.npz",
        fit_key=_keys.fit_key(args.seed),
        threshold=args.threshold,
    )
    try:
        if chosen is not None:
            certificate = sensitivity(
                problem, design, vary=chosen.vary, nominal=chosen.nominal, **common
            )
            extra: dict[str, Any] = {"slope_norm": chosen.norm}
        else:
            certificate = certify(problem, design, **common)
            extra = {}
    except KeyboardInterrupt:
        print(
            f"interrupted; the finished blocks are saved in {out}/. Run the same command "
            "again to resume.",
            file=sys.stderr,
        )
        return 130
    if code_changes:
        # The design file was written for this problem before its code changed: say so.
        extra["design_file_code_changes"] = list(code_changes)
    if extra:
        provenance = {**certificate.provenance, **extra}
        certificate = dataclasses.replace(certificate, provenance=provenance)
    path = certificate.save(out / f"certificate-{kind}.json")
    print(certificate.summary_table())
    if chosen is not None:
        print(f"||Δφ||: {chosen.norm}" + (f"; {chosen.caution}" if chosen.caution else ""))
    print(f"wrote {path}")
    return 0


def command_certify(args: argparse.Namespace) -> int:
    return _certify_common(args, "worst-case")


def command_sensitivity(args: argparse.Namespace) -> int:
    return _certify_common(args, "sensitivity")


def command_fit_gev(args: argparse.Namespace) -> int:
    from assay._keys import fit_key
    from assay.certify.gev import fit_gev
    from assay.certify.maxima_csv import read_maxima_csv
    from assay.pipeline import check_settings

    check_settings(content=args.level, confidence=args.level, seed=args.seed)
    values = read_maxima_csv(args.file, args.column, negate=args.negate)
    fit = fit_gev(values, args.method, key=fit_key(args.seed))
    bound = fit.bound(content=args.level, confidence=args.level)
    record = {
        "mu": fit.mu,
        "sigma": fit.sigma,
        "xi": fit.xi,
        "se_mu": fit.se_mu,
        "se_sigma": fit.se_sigma,
        "se_xi": fit.se_xi,
        "nll": fit.nll,
        "bound": bound,
    }
    if args.json:
        print(json.dumps(record))
        return 0
    print(
        table(
            [
                ("mu", fit.mu, fit.se_mu),
                ("sigma", fit.sigma, fit.se_sigma),
                ("xi", fit.xi, fit.se_xi),
            ],
            ("parameter", "estimate", "standard error"),
        )
    )
    print(f"negative log-likelihood: {fit.nll:.6g}  ({fit.n} values, {args.method})")
    print(
        f"{args.level:.0%}/{args.level:.0%} upper tolerance bound: {bound:.6g} "
        f"(P(xi < 0) = {fit.prob_bounded():.3f})"
    )
    for warning in fit.warnings:
        print(f"warning: {warning}")
    return 0


def _parents(text: str | None, known: Sequence[str]) -> list[str]:
    """The parents `--parents` names (all known ones when it is not given)."""
    if not text:
        return sorted(known)
    parents = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in dict.fromkeys(parents) if name not in known]
    if unknown or not parents:
        found = f"unknown parent(s) {unknown}" if unknown else "no parent named"
        raise UsageError(f"--parents: {found}; the known parents are {sorted(known)}")
    repeated = sorted({name for name in parents if parents.count(name) > 1})
    if repeated:
        raise UsageError(f"--parents names {repeated} more than once; give each parent once")
    return parents


def command_coverage(args: argparse.Namespace) -> int:
    from assay.certify.coverage import PARENTS
    from assay.certify.studies import coverage_studies
    from assay.pipeline import check_output, check_settings

    check_settings(
        blocks=args.blocks,
        block_size=args.block_size,
        content=args.level,
        confidence=args.level,
        seed=args.seed,
    )
    if args.repetitions < 1:
        raise UsageError(f"--repetitions must be an integer >= 1, got {args.repetitions}")
    if args.battery is not None:
        return _battery(args)
    parents = _parents(args.parents, list(PARENTS))
    out = check_output(args.out, kind="file") if args.out else None
    try:
        results = coverage_studies(
            parents,
            seed=args.seed,
            block_size=args.block_size,
            blocks=args.blocks,
            repetitions=args.repetitions,
            content=args.level,
            confidence=args.level,
            method=args.method,
            executor=_executor(args),
            store=out,
        )
    except KeyboardInterrupt:
        return _interrupted(out, "parents")
    rows = []
    for parent, result in results.items():
        for rule, row in result["rules"].items():
            interval = f"[{row['ci_low']:.3f}, {row['ci_high']:.3f}]"
            rows.append(
                (parent, rule, row["fraction"], interval, row["absent"], row["median_ratio"])
            )
    print(
        table(
            rows,
            ("parent", "rule", "coverage", "95% interval", "absent", "median bound / truth"),
        )
    )
    if out is not None:
        print(f"wrote {out}")
    return 0


def _battery(args: argparse.Namespace) -> int:
    """`assay coverage --battery NAME`: the stated bound on every parent, block size and count."""
    from assay.certify.coverage import BATTERIES
    from assay.certify.studies import read_battery_store, run_stored_battery
    from assay.pipeline import check_output

    out = check_output(args.out, kind="file") if args.out else None
    done = read_battery_store(out, args.battery, level=args.level, seed=args.seed)
    parents, sizes, counts, repetitions = BATTERIES[args.battery]
    print(
        f"battery {args.battery!r}: {len(parents)} parents x block sizes {list(sizes)} x "
        f"blocks {list(counts)}, {repetitions} certificates each"
        + (f"; {len(done)} cells resumed from {out}" if done else ""),
        file=sys.stderr,
    )
    try:
        cells = run_stored_battery(
            args.battery, seed=args.seed, level=args.level, store=out, done=done
        )
    except KeyboardInterrupt:
        return _interrupted(out, "cells")
    print(battery_table(cells))
    if out is not None:
        print(f"wrote {out}")
    return 0


def battery_table(cells: Mapping[str, Any]) -> str:
    """The battery as a Markdown table, one row a cell (what docs/soundness.md shows); for a
    battery with the threshold model, the two methods side by side."""
    if cells and all(cell.pot is not None for cell in cells.values()):
        return _pot_battery_table(cells)
    lines = [
        "| parent | ξ | block size | blocks | coverage (95% interval) | median bound / truth "
        "| stated rule: calibrated / order / none | calibrated GEV alone |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for cell in cells.values():
        stated = cell.stated
        used = cell.rules_used
        alone = cell.calibrated
        alone_text = f"{alone.fraction:.3f} of {alone.present}" if alone.present else "n/a"
        lines.append(
            f"| {cell.parent} | {cell.xi:g} | {cell.block_size:,} | {cell.blocks:,} | "
            f"{stated.fraction:.3f} [{stated.ci_low:.3f}, {stated.ci_high:.3f}] | "
            f"{stated.median_ratio:.3f} | {used['calibrated']} / {used['order']} / "
            f"{used['none']} | {alone_text} |"
        )
    return "\n".join(lines)


def _pot_battery_table(cells: Mapping[str, Any]) -> str:
    """The stated bound and the threshold model's bound on the same certificates."""

    def coverage(rule: Any) -> str:
        if not rule.present:
            return "n/a"
        return f"{rule.fraction:.3f} [{rule.ci_low:.3f}, {rule.ci_high:.3f}]"

    lines = [
        "| parent | ξ | block size | blocks | stated: coverage (95% interval) | stated: median "
        "bound / truth | POT: coverage (95% interval) | POT: median bound / truth | POT: "
        "no bound |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for cell in cells.values():
        stated, pot = cell.stated, cell.pot
        lines.append(
            f"| {cell.parent} | {cell.xi:g} | {cell.block_size:,} | {cell.blocks:,} | "
            f"{coverage(stated)} | {stated.median_ratio:.3f} | {coverage(pot)} | "
            f"{pot.median_ratio:.3f} | {pot.absent} |"
        )
    return "\n".join(lines)


def _interrupted(out: str | Path | None, items: str) -> int:
    """Say what an interrupted study kept and how to resume; the exit status for Ctrl-C."""
    if out:
        kept = f"finished {items} are kept in {out}; the same command resumes"
    else:
        kept = f"nothing was kept (give --out FILE to keep finished {items})"
    print(f"interrupted; {kept}", file=sys.stderr)
    return 130


def _seeds(text: str) -> list[int]:
    try:
        if ".." in text:
            first, last = (int(part) for part in text.split(".."))
            return list(range(first, last + 1))
        return [int(part) for part in text.split(",")]
    except ValueError:
        raise UsageError(
            f"--seeds takes a range like 0..9 or a list like 1,5,7, got {text!r}"
        ) from None


def command_sweep(args: argparse.Namespace) -> int:
    from assay._io import atomic_write_json
    from assay._keys import SEED_LIMIT
    from assay.pipeline import check_output, check_settings
    from assay.sweep import sweep

    check_settings(**_optimize_settings(args))
    seeds = _seeds(args.seeds)
    bad = [seed for seed in seeds if not 0 <= seed < SEED_LIMIT]
    if bad:
        raise UsageError(f"--seeds must be integers in [0, 2**63), got {bad}")
    if args.out:
        check_output(args.out, kind="file")
    executor = _executor(args)
    try:
        result = sweep(
            args.case,
            _problem_options(args),
            seeds,
            executor=executor,
            store=args.out,
            samples=args.samples,
            risk=args.risk,
            variance_weight=args.variance_weight,
            method=args.method,
            gradient=args.gradient,
            max_iterations=args.max_iterations,
            starts=args.starts,
        )
    except KeyboardInterrupt:
        return _interrupted(args.out, "seeds")
    print(
        table(
            [
                (r.seed, r.objective, r.mean, r.variance, r.status, r.iterations, r.time)
                for r in result.rows
            ],
            ("seed", "objective", "mean", "variance", "status", "iterations", "time (s)"),
        )
    )
    print(f"best: seed {result.best.seed}; {len(seeds)} runs in {result.wall_time:.1f} s")
    if args.out:
        atomic_write_json(Path(args.out), result.to_dict())
        print(f"wrote {args.out}")
    return 0


def command_report(args: argparse.Namespace) -> int:
    from assay.report.html import write_report

    print(f"wrote {write_report(args.run_dir)}")
    return 0


def command_new(args: argparse.Namespace) -> int:
    from assay.new import write_problem_template

    path = Path(args.name if args.name.endswith(".py") else f"{args.name}.py")
    write_problem_template(path)
    print(f"wrote {path}: edit it, then run `assay run {path}:make`")
    return 0


# --- the parser ----------------------------------------------------------------------------------


def _add_case(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "case", help="a built-in case (see `assay cases`) or path/to/file.py:factory"
    )
    _add_problem_options(parser)


def _add_problem_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--variant", help="the case's variant, e.g. corrected or paper")
    parser.add_argument(
        "--option",
        action="append",
        metavar="NAME=VALUE",
        help="another option of the case's factory, e.g. network_key=18 (repeatable)",
    )


def _add_optimize_options(parser: argparse.ArgumentParser) -> None:
    from assay.optimize import METHODS

    parser.add_argument("--samples", type=int, default=512, help="sample set size N (512)")
    parser.add_argument(
        "--variance-weight",
        type=float,
        help="weight λ of the variance: the risk mean + λ*variance (0.1 where --risk is left out)",
    )
    parser.add_argument(
        "--risk",
        help='what to minimize over the sample set, e.g. "mean + 0.1*variance + '
        '2*cvar(0.99, max_estimation_error)" (default "mean + 0.1*variance"; docs/risk.md)',
    )
    parser.add_argument(
        "--method",
        choices=METHODS,
        default="L-BFGS-B",
        help="the optimizer (L-BFGS-B; of these only SLSQP and trust-constr honour a problem's "
        "constraints)",
    )
    parser.add_argument(
        "--gradient",
        choices=("ad", "fd"),
        default="ad",
        help="gradients by automatic differentiation (ad, the default) or finite differences",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="random seed; it draws the sample set (0)"
    )
    parser.add_argument(
        "--max-iterations", type=int, default=100, help="the optimizer's iteration limit (100)"
    )
    parser.add_argument(
        "--starts",
        type=int,
        default=1,
        help="optimize from the design and STARTS - 1 others (Latin hypercube in the bounds) on "
        "the same sample set, together; the best by objective wins (1)",
    )


def _add_sampling_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--threshold",
        type=float,
        help="count the runs above this value among all simulations, with a Clopper-Pearson "
        "interval (default: the stated bound)",
    )
    parser.add_argument("--blocks", type=int, default=1000, help="block maxima to fit (1000)")
    parser.add_argument("--block-size", type=int, default=1000, help="runs per block (1000)")
    parser.add_argument("--holdout", type=int, default=200, help="held-out blocks (200)")
    parser.add_argument(
        "--precision",
        choices=("double", "single"),
        default="double",
        help="simulate certification runs in float64 (double, the default) or float32 (single: "
        "faster, for simulators that compute in their inputs' precision)",
    )


_METRIC_HELP = (
    "the metric to certify, also the one whose slopes a sensitivity bounds (default: the case's "
    "certify_metric, else cost)"
)
"""One help text for `--metric` in every command: the rule of `assay.cases.certified_metric`."""
_SPEC_HELP = (
    "an STL requirement on the case's signals, e.g. \"G(clearance > 0) & F[0,30](goal_distance < "
    '0.5)": the metric "requirement" becomes its violation (negative robustness) and is '
    "certified unless --metric names another (docs/stl.md)"
)
_FIT_HELP = "how the GEV is fitted: maximum likelihood (mle, the default) or NUTS (bayes)"
_LEVEL_HELP = "the bound's content and confidence (0.97)"
_CERTIFY_SEED_HELP = "random seed; with the seed of an `assay run`, its blocks and fit key (0)"


def build_parser() -> argparse.ArgumentParser:
    """The `assay` argument parser with every subcommand."""
    from assay import __version__
    from assay.certify.fit_methods import FIT_METHODS

    parser = argparse.ArgumentParser(
        prog="assay",
        description="Optimize robot designs with exact gradients, then certify them with "
        "extreme-value statistics.",
    )
    parser.add_argument("--version", action="version", version=f"assay {__version__}")
    quiet = "print only results and errors"
    parser.add_argument("--quiet", action="store_true", help=quiet)
    commands = parser.add_subparsers(
        dest="command", metavar="COMMAND", help="`assay COMMAND --help` lists its options"
    )

    cases = commands.add_parser("cases", help="list the built-in cases")
    cases.set_defaults(handler=command_cases)

    optimize = commands.add_parser("optimize", help="optimize a design")
    _add_case(optimize)
    _add_optimize_options(optimize)
    optimize.add_argument(
        "--out", default="runs/optimize", help="run directory (default runs/optimize)"
    )
    optimize.set_defaults(handler=command_optimize)

    for name, handler, text in [
        ("run", command_run, "optimize, certify initial and optimized designs, write figures"),
        ("ablate", command_ablate, "re-solve with FD gradients and without variance weight"),
    ]:
        sub = commands.add_parser(name, help=text)
        sub.add_argument("case", nargs="?", help="a built-in case or path/to/file.py:factory")
        _add_problem_options(sub)
        sub.add_argument("--config", help="a run.toml, or a run directory to reproduce")
        _add_optimize_options(sub)
        if name == "run":  # an ablation certifies nothing, so it has no candidates to screen
            sub.add_argument(
                "--candidates",
                type=int,
                default=1,
                metavar="M",
                help="screen the M best distinct optima of the starts with a certificate of 200 "
                "blocks each (fewer with fewer --blocks) and keep the lowest bound, then "
                "certify it in full; M <= --starts (1: the best by objective)",
            )
        _add_sampling_options(sub)
        sub.add_argument("--fit", choices=FIT_METHODS, default="mle", help=_FIT_HELP)
        sub.add_argument("--metric", help=_METRIC_HELP)
        sub.add_argument("--spec", help=_SPEC_HELP)
        _add_executor_options(sub)
        sub.add_argument("--out", help="run directory (default runs/CASE)")
        sub.set_defaults(handler=handler, **dict.fromkeys(_RUN_SETTINGS))

    from assay.certify.varied import SCALE_RATIO_LIMIT

    for name, handler, text in [
        ("certify", command_certify, "bound the worst case of a metric (Algorithm 1)"),
        ("sensitivity", command_sensitivity, "bound the sensitivity to exogenous names (Alg. 2)"),
    ]:
        sub = commands.add_parser(name, help=text)
        _add_case(sub)
        sub.add_argument("--design", help="design.json from a run (default: the initial design)")
        sub.add_argument(
            "--allow-code-change",
            action="store_true",
            help="read --design although the problem's code changed since the file was written "
            "(its structure, exogenous names and metrics must still match); the certificate "
            "records the differences",
        )
        sub.add_argument("--metric", help=_METRIC_HELP)
        sub.add_argument("--spec", help=_SPEC_HELP)
        _add_sampling_options(sub)
        sub.add_argument("--method", choices=FIT_METHODS, default="mle", help=_FIT_HELP)
        sub.add_argument("--level", type=float, default=0.97, help=_LEVEL_HELP)
        sub.add_argument("--seed", type=int, default=0, help=_CERTIFY_SEED_HELP)
        sub.add_argument(
            "--out",
            help=f"output folder (default runs/{name}-CASE-HASH, HASH naming the case, its "
            "options, the design, metric, seed, block size and precision: another design gets "
            "another folder, the same command resumes in its own)",
        )
        if name == "sensitivity":
            sub.add_argument(
                "--vary",
                help="comma-separated exogenous names (default: the case's sensitivity study, "
                "else every name, refused when their scales differ by more than "
                f"{SCALE_RATIO_LIMIT:g}x); the others are held at the case's nominal values. "
                "The slopes' norm is Euclidean over the varied names' entries, unweighted",
            )
        _add_executor_options(sub)
        sub.set_defaults(handler=handler)

    fit = commands.add_parser("fit-gev", help="fit a GEV to a column of maxima in a CSV file")
    fit.add_argument("file", help="a CSV file with a header row")
    fit.add_argument("--column", help="column name (needed when there are several)")
    fit.add_argument("--negate", action="store_true", help="fit -x (minima as maxima)")
    fit.add_argument("--method", choices=FIT_METHODS, default="mle", help=_FIT_HELP)
    fit.add_argument("--level", type=float, default=0.97, help=_LEVEL_HELP)
    fit.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed for bayes: the fit key of `assay run` and `assay certify` with this seed (0)",
    )
    fit.add_argument("--json", action="store_true", help="print one JSON object")
    fit.set_defaults(handler=command_fit_gev)

    coverage = commands.add_parser("coverage", help="how often bounds hold on known parents")
    coverage.add_argument(
        "--battery",
        choices=BATTERY_NAMES,
        help="run a battery of the stated bound over parents, block sizes and block counts "
        "(quick: 6 parents at 200 blocks of 100; full: every parent at block sizes 10, 100, "
        "1000 and 100, 200, 1000 blocks, 200 certificates each; pot: 8 parents at 200 blocks "
        "of 100, the threshold model beside the stated bound on the same blocks)",
    )
    coverage.add_argument("--parents", help="comma-separated parents (default: all)")
    coverage.add_argument(
        "--repetitions", type=int, default=100, help="certificates per parent (100)"
    )
    coverage.add_argument(
        "--blocks", type=int, default=200, help="block maxima per certificate (200)"
    )
    coverage.add_argument("--block-size", type=int, default=1000, help="draws per block (1000)")
    coverage.add_argument("--level", type=float, default=0.97, help=_LEVEL_HELP)
    coverage.add_argument("--method", choices=FIT_METHODS, default="mle", help=_FIT_HELP)
    coverage.add_argument("--seed", type=int, default=0, help="random seed of the study (0)")
    coverage.add_argument("--out", help="write the study as JSON here")
    _add_executor_options(coverage)
    coverage.set_defaults(handler=command_coverage)

    sweep = commands.add_parser("sweep", help="optimize once per seed and tabulate the results")
    _add_case(sweep)
    _add_optimize_options(sweep)
    sweep.add_argument("--seeds", default="0..9", help="a range 0..9 or a list 1,5,7")
    sweep.add_argument(
        "--out", help="write the table as JSON here, seed by seed (a rerun resumes from it)"
    )
    _add_executor_options(sweep)
    sweep.set_defaults(handler=command_sweep)

    report = commands.add_parser("report", help="rebuild report.html of a run directory")
    report.add_argument("run_dir", help="a run directory written by `assay run`")
    report.set_defaults(handler=command_report)

    new = commands.add_parser("new", help="write a commented problem file to start from")
    new.add_argument("name", help="file name, e.g. my_robot (.py is added)")
    new.set_defaults(handler=command_new)
    for command in commands.choices.values():
        # After the command too; left out there, it keeps the value given before the command.
        command.add_argument("--quiet", action="store_true", default=argparse.SUPPRESS, help=quiet)
    return parser


_LEVEL_AND_FIT_OPTIONS = {"fit": "--method", "content": "--level", "confidence": "--level"}
"""The options of `certify`, `sensitivity`, `fit-gev` and `coverage` whose `RunConfig` names
differ: their `--method` is the fit's, and `--level` sets both content and confidence."""


def _option_name(args: argparse.Namespace, setting: str) -> str:
    """What the user called a setting: its option where it came from the command line."""
    if args.command in ("run", "ablate"):
        if setting in _RUN_SETTINGS:
            given = getattr(args, setting, None) is not None
            return "--" + setting.replace("_", "-") if given else setting
        # Else from --config (whose errors name the file) or RunConfig's default.
        return {"out": "--out", "options": "--option"}.get(setting, setting)
    fits = args.command in ("certify", "sensitivity", "fit-gev", "coverage")
    if fits and setting in _LEVEL_AND_FIT_OPTIONS:
        return _LEVEL_AND_FIT_OPTIONS[setting]
    return "--" + setting.replace("_", "-")


def _error_message(args: argparse.Namespace, error: ValueError) -> str:
    """The error in one line; a refused setting named as the option the user gave."""
    pipeline = sys.modules.get("assay.pipeline")
    if pipeline is not None and isinstance(error, pipeline.SettingError):
        return error.named(_option_name(args, error.setting))
    return str(error)


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Stop on SIGTERM (a scheduler's or `kill`'s) as on Ctrl-C: saving what was done."""

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the `assay` command; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    _configure_logging(args.quiet)
    _configure_jax()
    handler: Callable[[argparse.Namespace], int] = args.handler
    try:
        with _sigterm_as_interrupt():
            return handler(args)
    except ValueError as error:
        print(f"assay: error: {_error_message(args, error)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("assay: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
