"""The `assay` command: optimize, certify and report on built-in cases or your own problems."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

logger = logging.getLogger("assay")


class UsageError(ValueError):
    """Bad input on the command line: reported in one line, exit status 2."""


def _configure_jax() -> None:
    """Use every core as a JAX host device and float64 numerics, before JAX starts a backend.

    Set `XLA_FLAGS` yourself to override the device count.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        count = os.cpu_count() or 1
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={count}".strip()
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


def _problem_options(args: argparse.Namespace) -> dict[str, Any]:
    return {"variant": args.variant} if getattr(args, "variant", None) else {}


def _load(args: argparse.Namespace):
    from assay.cases import load_problem

    return load_problem(args.case, **_problem_options(args))


def command_cases(args: argparse.Namespace) -> int:
    from assay.cases import CASES

    print(table([(name, text) for name, (_, text) in sorted(CASES.items())], ("case", "what")))
    return 0


def command_optimize(args: argparse.Namespace) -> int:
    import jax

    from assay.optimize import optimize
    from assay.runs import write_optimization

    problem = _load(args)
    out = Path(args.out)
    result = optimize(
        problem,
        key=jax.random.key(args.seed),
        samples=args.samples,
        variance_weight=args.variance_weight,
        method=args.method,
        gradient=args.gradient,
        max_iterations=args.max_iterations,
        checkpoint=out / "optimize-checkpoint.npz",
    )
    write_optimization(out, problem, result, args.case, _problem_options(args))
    print(
        table(
            [
                ("objective", result.initial_objective, result.objective),
                ("mean cost", result.initial_mean, result.mean),
                ("variance", result.initial_variance, result.variance),
            ],
            ("", "initial", "optimized"),
        )
    )
    print(
        f"{result.status} after {result.iterations} iterations ({result.evaluations} evaluations) "
        f"in {result.run_time:.2f} s, {result.compile_time:.2f} s of it compiling"
    )
    if result.status == "interrupted":
        print(f"interrupted: run the same command again to resume from {out}")
        return 130
    print(f"wrote {out}/design.json, history.csv, optimize.json")
    return 0


# --- the parser ----------------------------------------------------------------------------------


def _add_case(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "case", help="a built-in case (see `assay cases`) or path/to/file.py:factory"
    )
    parser.add_argument("--variant", help="the case's variant, e.g. corrected or paper")


def _add_optimize_options(parser: argparse.ArgumentParser) -> None:
    from assay.optimize import METHODS

    parser.add_argument("--samples", type=int, default=512, help="sample set size N (512)")
    parser.add_argument(
        "--variance-weight", type=float, default=0.1, help="weight λ of the variance (0.1)"
    )
    parser.add_argument("--method", choices=METHODS, default="L-BFGS-B")
    parser.add_argument("--gradient", choices=("ad", "fd"), default="ad")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")
    parser.add_argument("--max-iterations", type=int, default=100)


def build_parser() -> argparse.ArgumentParser:
    """The `assay` argument parser with every subcommand."""
    from assay import __version__

    parser = argparse.ArgumentParser(
        prog="assay",
        description="Optimize robot designs with exact gradients, then certify them with "
        "extreme-value statistics.",
    )
    parser.add_argument("--version", action="version", version=f"assay {__version__}")
    parser.add_argument("--quiet", action="store_true", help="print only results and errors")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    cases = commands.add_parser("cases", help="list the built-in cases")
    cases.set_defaults(handler=command_cases)

    optimize = commands.add_parser("optimize", help="optimize a design")
    _add_case(optimize)
    _add_optimize_options(optimize)
    optimize.add_argument("--out", default="runs/optimize", help="run directory")
    optimize.set_defaults(handler=command_optimize)
    return parser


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
        return handler(args)
    except ValueError as error:
        print(f"assay: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("assay: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
