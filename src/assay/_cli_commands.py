"""The `assay` command's subcommands: each reads its arguments, calls the library and prints.

One `command_NAME(args) -> exit status` per subcommand of `assay.cli.build_parser`. The
settings are checked by the library's rules (`assay.run_settings.check_settings`) before any
work; the libraries they call are imported when the command runs, so that `assay --help`
starts fast.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from assay._cli_args import (
    UsageError,
    executor,
    fit_settings,
    optimize_settings,
    parents,
    problem_of,
    problem_options,
    run_config,
    seeds,
)
from assay._cli_output import (
    battery_table,
    bound_level,
    interrupted,
    objective_rows,
    print_candidates,
    print_design,
    table,
)

__all__ = [
    "command_ablate",
    "command_cases",
    "command_certify",
    "command_coverage",
    "command_failure_probability",
    "command_falsify",
    "command_fit_gev",
    "command_new",
    "command_optimize",
    "command_repair",
    "command_report",
    "command_run",
    "command_sensitivity",
    "command_sweep",
]


def command_cases(args: argparse.Namespace) -> int:
    """`assay cases`: the built-in cases and what each is."""
    from assay.cases import CASES, load_case

    rows = [(name, load_case(name).description) for name in sorted(CASES)]
    print(table(rows, ("case", "what")))
    return 0


def command_optimize(args: argparse.Namespace) -> int:
    """`assay optimize`: optimize a case's design and write the run directory's optimization."""
    from assay._keys import optimization_key
    from assay.optimize import Status, optimize
    from assay.run_settings import check_output, check_settings
    from assay.runs import write_optimization

    settings = optimize_settings(args)
    check_settings(**settings, seed=args.seed)
    problem = problem_of(args)
    check_settings(problem, method=args.method, risk=args.risk)
    out = check_output(args.out)
    result = optimize(
        problem,
        key=optimization_key(args.seed),
        checkpoint=out / "optimize-checkpoint.npz",
        **settings,
    )
    write_optimization(out, problem, result, args.case, problem_options(args))
    print(table(objective_rows(result), ("", "initial", "optimized")))
    print(
        f"{result.status} after {result.iterations} iterations ({result.evaluations} evaluations) "
        f"in {result.run_time:.2f} s, {result.compile_time:.2f} s of it compiling"
    )
    if result.status is Status.INTERRUPTED:
        print(f"interrupted: run the same command again to resume from {out}")
        return 130
    print_design(problem, problem.design, result.design, out)
    print(f"wrote {out}/design.json, history.csv, optimize.json")
    return 0


def command_run(args: argparse.Namespace) -> int:
    """`assay run`: optimize, certify the initial and the optimized design, write figures."""
    from assay.pipeline import run
    from assay.progress import simulation_progress
    from assay.runs import load_design

    config = run_config(args)
    out = Path(args.out or f"runs/{Path(config.case.split(':')[0]).stem}")
    problem = config.validate(out)  # before a cluster starts; `run` checks again, at no cost
    cluster = executor(args)
    try:
        if cluster is None:
            summary = run(config, out, progress=simulation_progress(args.quiet))
        else:
            with cluster:
                summary = run(
                    config, out, progress=simulation_progress(args.quiet), executor=cluster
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
    level = bound_level(config.content, config.confidence)
    print(
        table(
            [
                ("mean cost", initial["mean"], optimized["mean"]),
                ("variance of cost", initial["variance"], optimized["variance"]),
                (f"{level} bound on {metric}", initial["bound"], optimized["bound"]),
            ],
            ("", "initial", "optimized"),
        )
    )
    if summary["improvement"] is not None:
        print(f"improvement (initial bound / optimized bound): {summary['improvement']:.2f}x")
    if summary.get("candidates"):
        print_candidates(summary["candidates"], metric)
    timings = summary["timings"]
    extra = "".join(
        f", {stage} {timings[stage]:.1f} s"
        for stage in ("challenge", "failure")
        if stage in timings
    )
    print(
        f"times: compile {timings['compile']:.1f} s, optimize {timings['optimize']:.1f} s "
        f"(compile included), certify {timings['certify']:.1f} s{extra}"
    )
    print_design(problem, problem.design, load_design(out / "design.json", problem), out)
    print(summary["statements"]["optimized"])
    failure = summary.get("failure")
    if failure is not None:
        print(
            f"failure rate ({metric} > {failure['threshold']:g}): {failure['estimate']:.3g}, "
            f"95% interval [{failure['lower']:.3g}, {failure['upper']:.3g}]; "
            f"{failure['modes']} failure modes (report: How it fails)"
        )
    print(f"wrote {out}/")
    return 0


def command_ablate(args: argparse.Namespace) -> int:
    """`assay ablate`: the run's optimization again with FD gradients and with the mean alone."""
    from assay.pipeline import ablate

    config = run_config(args)
    out = Path(args.out or f"runs/{Path(config.case.split(':')[0]).stem}-ablation")
    config.validate(out)  # before a cluster starts; `ablate` checks again, at no cost
    cluster = executor(args)
    try:
        if cluster is None:
            rows = ablate(config, out)
        else:
            with cluster:
                rows = ablate(config, out, executor=cluster)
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
    """`assay certify` (`kind` "worst-case") and `assay sensitivity`: one certificate of a
    case's design, on the streams of `assay run` with the same seed."""
    import dataclasses

    from assay import _keys
    from assay.cases import certified_metric, load_case
    from assay.certify.certificate import certify, sensitivity
    from assay.certify.folders import certificate_folder
    from assay.certify.varied import varied_names
    from assay.progress import SimulationProgress
    from assay.run_config import certificate_options, problem_spec
    from assay.run_settings import check_output, check_settings
    from assay.runs import read_design

    names = ("metric", "blocks", "block_size", "holdout", "threshold", "precision", "fit")
    settings = fit_settings(args, (*names, "content", "confidence", "seed"))
    check_settings(**settings)
    problem = problem_of(args)
    check_settings(problem, metric=args.metric)
    metric = certified_metric(args.case, args.metric, problem, requirement=args.spec)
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
            problem_options(args),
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
        executor=executor(args),
        # A problem with a --spec requirement is sent to remote workers by value.
        problem_spec=problem_spec(args.case, problem_options(args), args.spec),
        key=stream(args.seed),
        metric=metric,
        store=out / f"maxima-{kind}.npz",
        threshold=args.threshold,
        **certificate_options(settings),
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
    if args.challenge:
        if certificate.credibly_bounded:
            from assay.failure import challenge

            certificate = challenge(
                problem,
                design,
                certificate,
                key=_keys.challenge_key(args.seed),
                nominal=chosen.nominal if chosen is not None else None,
            )
        else:
            print("--challenge: the certificate states no end point; nothing to challenge")
    path = certificate.save(out / f"certificate-{kind}.json")
    print(certificate.summary_table())
    if chosen is not None:
        print(f"||Δφ||: {chosen.norm}" + (f"; {chosen.caution}" if chosen.caution else ""))
    print(f"wrote {path}")
    return 0


def command_certify(args: argparse.Namespace) -> int:
    """`assay certify`: bound the worst case of a metric (Algorithm 1)."""
    return _certify_common(args, "worst-case")


def command_sensitivity(args: argparse.Namespace) -> int:
    """`assay sensitivity`: bound the sensitivity to exogenous names (Algorithm 2)."""
    return _certify_common(args, "sensitivity")


def _failure_question(args: argparse.Namespace) -> tuple[Any, Any, dict[str, Any]]:
    """The problem, the design and the failure that `assay failure-probability` and `assay
    falsify` study: `--design`'s design, else the case's initial one; the key of `--seed`, the
    metric of `--metric`, else the metric the case certifies (`assay.cases.certified_metric`),
    `--threshold` and `--method`, as keyword arguments of `failure_probability` and `falsify`."""
    from assay._keys import failure_key
    from assay.cases import certified_metric
    from assay.run_settings import check_settings
    from assay.runs import read_design

    problem = problem_of(args)
    check_settings(problem, metric=args.metric)
    metric = certified_metric(args.case, args.metric, problem)
    design = problem.design
    if args.design:
        design = read_design(args.design, problem, allow_code_change=args.allow_code_change).design
    failure = {
        "key": failure_key(args.seed),
        "metric": metric,
        "threshold": args.threshold,
        "method": args.method,
    }
    return problem, design, failure


def command_failure_probability(args: argparse.Namespace) -> int:
    """`assay failure-probability`: how likely one run of a design is to fail, with an
    interval."""
    import json

    from assay.failure import failure_probability

    problem, design, failure = _failure_question(args)
    result = failure_probability(
        problem, design, **failure, simulations=args.simulations, confidence=args.confidence
    )
    if args.json:
        print(json.dumps(result.to_dict()))
        return 0
    kind = "exact" if result.exact else "approximate"
    print(
        f"P({result.metric} > {args.threshold:g}) = {result.estimate:.3g}, "
        f"{args.confidence:.0%} {kind} interval [{result.lower:.3g}, {result.upper:.3g}] "
        f"({args.method}, {result.simulations:,} runs, effective sample size "
        f"{result.effective_sample_size:.3g})"
    )
    return 0


def command_falsify(args: argparse.Namespace) -> int:
    """`assay falsify`: failures of a design that are likely under the prior, by mode."""
    from assay.failure import falsify
    from assay.run_settings import check_output

    problem, design, failure = _failure_question(args)
    out = check_output(args.out)
    found = falsify(problem, design, **failure, chains=args.chains, steps=args.steps)
    metric = failure["metric"]
    found.save(out)
    rate = 1000.0 * found.failures / found.simulations
    print(
        f"{found.failures} failures of {failure['metric']} > {args.threshold:g} in "
        f"{found.simulations:,} runs ({rate:.1f} per 1,000, {args.method}), "
        f"{len(found.modes)} modes"
    )
    rows = [(i, mode.size, mode.mass, mode.value) for i, mode in enumerate(found.modes[:8])]
    if rows:
        print(table(rows, ("mode", "failures", "prior mass", metric)))
    print(f"wrote {out}/")
    return 0


def command_repair(args: argparse.Namespace) -> int:
    """`assay repair`: rounds of failure search and design steps, and the design before and
    after checked alike."""
    from assay._io import atomic_write_json
    from assay.failure import repair
    from assay.run_settings import check_output
    from assay.runs import save_design

    problem, design, failure = _failure_question(args)
    out = check_output(args.out)
    out.mkdir(parents=True, exist_ok=True)
    certificate: bool | dict[str, Any] = False
    if args.blocks:
        certificate = {"blocks": args.blocks, "block_size": args.block_size}
    result = repair(
        problem,
        design,
        **failure,
        rounds=args.rounds,
        weight=args.weight,
        samples=args.samples,
        chains=args.chains,
        steps=args.steps,
        simulations=args.simulations,
        certificate=certificate,
        checkpoint=out / "repair.npz",
    )
    atomic_write_json(out / "repair.json", result.to_dict())
    save_design(
        out / "design.json",
        problem,
        problem.unflatten(result.design),
        args.case,
        problem_options(args),
    )
    rows = [
        (r.round, r.found, r.kept, r.objective_before, r.objective_after, r.penalty)
        for r in result.rounds
    ]
    print(table(rows, ("round", "failures found", "kept", "J before", "J after", "penalty")))
    summary = []
    for name, check in (("before", result.before), ("after", result.after)):
        rate, bound = check.failure, check.certificate and check.certificate.bound
        summary.append((name, check.mean_cost, rate.estimate, rate.lower, rate.upper, bound))
    failing = f"P({result.metric} > {result.threshold:g})"
    print(table(summary, ("design", "mean cost", failing, "lower", "upper", "bound")))
    print(f"stopped: {result.stopped}; wrote {out}/")
    return 0


def command_fit_gev(args: argparse.Namespace) -> int:
    """`assay fit-gev`: fit a GEV to a column of maxima in a CSV file."""
    from assay._keys import fit_key
    from assay.certify.gev import fit_gev
    from assay.certify.maxima_csv import read_maxima_csv
    from assay.run_settings import check_settings

    check_settings(**fit_settings(args, ("content", "confidence", "seed")))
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
        import json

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


def command_coverage(args: argparse.Namespace) -> int:
    """`assay coverage`: how often the bounds hold on parents of known quantiles."""
    from assay.certify.coverage import PARENTS
    from assay.certify.rules import STATED_RULE
    from assay.certify.studies import coverage_studies
    from assay.run_settings import check_output, check_settings

    settings = fit_settings(args, ("blocks", "block_size", "content", "confidence", "seed"))
    check_settings(**settings)
    if args.repetitions < 1:
        raise UsageError(f"--repetitions must be an integer >= 1, got {args.repetitions}")
    if args.battery is not None:
        return _battery(args)
    named = parents(args.parents, list(PARENTS))
    out = check_output(args.out, kind="file") if args.out else None
    try:
        results = coverage_studies(
            named,
            repetitions=args.repetitions,
            method=args.method,
            executor=executor(args),
            store=out,
            **settings,
        )
    except KeyboardInterrupt:
        return interrupted(out, "parents")
    rows = []
    for parent, result in results.items():
        for rule, row in result["rules"].items():
            interval = f"[{row['ci_low']:.3f}, {row['ci_high']:.3f}]"
            name = f"{rule} (stated)" if rule == STATED_RULE else rule
            rows.append(
                (parent, name, row["fraction"], interval, row["absent"], row["median_ratio"])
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
    from assay.run_settings import check_output

    out = check_output(args.out, kind="file") if args.out else None
    done = read_battery_store(out, args.battery, level=args.level, seed=args.seed)
    named, sizes, counts, repetitions = BATTERIES[args.battery]
    print(
        f"battery {args.battery!r}: {len(named)} parents x block sizes {list(sizes)} x "
        f"blocks {list(counts)}, {repetitions} certificates each"
        + (f"; {len(done)} cells resumed from {out}" if done else ""),
        file=sys.stderr,
    )
    try:
        cells = run_stored_battery(
            args.battery, seed=args.seed, level=args.level, store=out, done=done
        )
    except KeyboardInterrupt:
        return interrupted(out, "cells")
    print(battery_table(cells))
    if out is not None:
        print(f"wrote {out}")
    return 0


def command_sweep(args: argparse.Namespace) -> int:
    """`assay sweep`: optimize once per seed and tabulate the results."""
    from assay._io import atomic_write_json
    from assay._keys import SEED_LIMIT
    from assay.run_settings import check_output, check_settings
    from assay.sweep import sweep

    settings = optimize_settings(args)
    check_settings(**settings)
    chosen = seeds(args.seeds)
    bad = [seed for seed in chosen if not 0 <= seed < SEED_LIMIT]
    if bad:
        raise UsageError(f"--seeds must be integers in [0, 2**63), got {bad}")
    if args.out:
        check_output(args.out, kind="file")
    cluster = executor(args)
    try:
        result = sweep(
            args.case,
            problem_options(args),
            chosen,
            executor=cluster,
            store=args.out,
            **settings,
        )
    except KeyboardInterrupt:
        return interrupted(args.out, "seeds")
    print(
        table(
            [
                (r.seed, r.objective, r.mean, r.variance, r.status, r.iterations, r.time)
                for r in result.rows
            ],
            ("seed", "objective", "mean", "variance", "status", "iterations", "time (s)"),
        )
    )
    print(f"best: seed {result.best.seed}; {len(chosen)} runs in {result.wall_time:.1f} s")
    if args.out:
        atomic_write_json(Path(args.out), result.to_dict())
        print(f"wrote {args.out}")
    return 0


def command_report(args: argparse.Namespace) -> int:
    """`assay report`: rebuild report.html of a run directory."""
    from assay.report.html import write_report

    print(f"wrote {write_report(args.run_dir)}")
    return 0


def command_new(args: argparse.Namespace) -> int:
    """`assay new`: write a commented problem file to start from."""
    from assay.new import write_problem_template

    path = Path(args.name if args.name.endswith(".py") else f"{args.name}.py")
    write_problem_template(path)
    print(f"wrote {path}: edit it, then run `assay run {path}:make`")
    return 0
