"""The `assay` command: optimize, certify and report on built-in cases or your own problems.

A thin layer over the library: this module builds the argument parser and runs a subcommand
(`main`); each subcommand (`assay._cli_commands`) reads its arguments into the library's values
(`assay._cli_args`), calls the library and prints what it returns (`assay._cli_output`). Bad
input is reported in one line with exit status 2, a refused setting by the option the user gave.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import logging
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from assay._cli_args import FIT_COMMANDS, FIT_OPTIONS, RUN_SETTINGS, UsageError
from assay._cli_commands import (
    command_ablate,
    command_cases,
    command_certify,
    command_coverage,
    command_failure_probability,
    command_falsify,
    command_fit_gev,
    command_new,
    command_optimize,
    command_repair,
    command_report,
    command_run,
    command_sensitivity,
    command_sweep,
)
from assay._cli_output import battery_table, table

__all__ = [
    "BATTERY_NAMES",
    "FAILURE_METHODS",
    "UsageError",
    "battery_table",
    "build_parser",
    "main",
    "table",
]

_NO_LIBRARY_REDUCTIONS = "--xla_cpu_experimental_ynn_fusion_type="
"""Keep XLA:CPU from handing small reductions to YNNPACK (jaxlib 0.10): under `vmap` each
`jnp.sum` over a 3-vector became a library call outside the fused loops, and AGV simulations
ran slower with it (docs/performance.md). Added only for the jaxlib versions this was measured
on, since XLA stops at a flag it does not know."""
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


BATTERY_NAMES = ("quick", "full", "pot")
"""The names of `assay.certify.coverage.BATTERIES` (kept here so that the parser does not
import the statistics; a test checks that they agree)."""

FAILURE_METHODS = ("mc", "is", "subset")
"""The methods of `assay.failure_probability`, kept here as `BATTERY_NAMES` is."""

FALSIFY_METHODS = ("mala", "hmc", "rmh", "random")
"""The methods of `assay.falsify`, kept here as `BATTERY_NAMES` is."""


# --- the parser ----------------------------------------------------------------------------------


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


def _add_case(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "case", help="a built-in case (see `assay cases`) or path/to/file.py:factory"
    )
    _add_problem_options(parser)


def _add_failure_command(
    commands: Any, name: str, summary: str, methods: tuple[str, ...], method_help: str
) -> argparse.ArgumentParser:
    """The parser of `assay failure-probability` or `assay falsify` with what they share: the
    design, the failure and a `--method` from `methods` (the first the default)."""
    parser: argparse.ArgumentParser = commands.add_parser(name, help=summary)
    _add_case(parser)
    parser.add_argument("--design", help="design.json from a run (default: the initial design)")
    parser.add_argument(
        "--allow-code-change",
        action="store_true",
        help="read --design although the problem's code changed since the file was written",
    )
    parser.add_argument("--metric", help=_METRIC_HELP)
    parser.add_argument(
        "--threshold", type=float, required=True, help="a failure is a run above this"
    )
    parser.add_argument("--seed", type=int, default=0, help="the key's seed (0)")
    parser.add_argument("--method", choices=methods, default=methods[0], help=method_help)
    return parser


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
    "the metric to certify, also the one whose slopes a sensitivity bounds and whose failures "
    "are counted and searched for (default: the case's certify_metric, else cost)"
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
            sub.add_argument(
                "--challenge",
                action=argparse.BooleanOptionalAction,
                help="search for runs above the optimized design's end point, and for pairs "
                "above the sensitivity certificate's, where they state one (default: on; "
                "--no-challenge skips it)",
            )
            sub.add_argument(
                "--falsify",
                type=float,
                metavar="T",
                help="study how the optimized design fails above T (the certified metric): "
                "failure rate over 100,000 runs with an exact interval, failure modes, failing "
                "draws against the prior; the report's section 'How it fails'",
            )
        _add_sampling_options(sub)
        sub.add_argument("--fit", choices=FIT_METHODS, default="mle", help=_FIT_HELP)
        sub.add_argument("--metric", help=_METRIC_HELP)
        sub.add_argument("--spec", help=_SPEC_HELP)
        _add_executor_options(sub)
        sub.add_argument("--out", help="run directory (default runs/CASE)")
        sub.set_defaults(handler=handler, **dict.fromkeys(RUN_SETTINGS))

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
        sub.add_argument(
            "--challenge",
            action="store_true",
            help="search for runs (pairs of runs, for a sensitivity certificate) above the "
            "certificate's end point (32 MALA chains of 400 steps, from the seed's own key); "
            "one found refutes the end point, and the certificate says so",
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

    failure = _add_failure_command(
        commands,
        "failure-probability",
        "how likely a run is to fail, with an interval",
        FAILURE_METHODS,
        "mc: crude Monte Carlo, exact interval; subset: subset simulation; is: importance "
        "sampling (docs/failure.md)",
    )
    failure.add_argument(
        "--simulations",
        type=int,
        help="mc and is: the runs (100,000 and 20,000); subset: the samples per level (1,000)",
    )
    failure.add_argument(
        "--confidence", type=float, default=0.95, help="the interval's confidence (0.95)"
    )
    failure.add_argument("--json", action="store_true", help="print one JSON object")
    failure.set_defaults(handler=command_failure_probability)

    search = _add_failure_command(
        commands,
        "falsify",
        "search the exogenous parameters for likely failures",
        FALSIFY_METHODS,
        "mala or hmc: gradient chains; rmh: random-walk chains; random: prior draws",
    )
    search.add_argument("--chains", type=int, default=32, help="Markov chains (32)")
    search.add_argument("--steps", type=int, default=400, help="steps of each chain (400)")
    search.add_argument(
        "--out",
        required=True,
        help="folder for failure_modes.json and failing_draws.npz",
    )
    search.set_defaults(handler=command_falsify)

    mend = _add_failure_command(
        commands,
        "repair",
        "repair a design against the failures a search finds (docs/failure.md)",
        FALSIFY_METHODS,
        "the search's method: mala or hmc: gradient chains; rmh: random-walk chains; random",
    )
    mend.add_argument("--rounds", type=int, default=3, help="search-and-step rounds (3)")
    mend.add_argument(
        "--weight", type=float, default=1.0, help="the penalty's weight against the mean cost (1)"
    )
    mend.add_argument("--samples", type=int, default=512, help="the mean cost's sample set (512)")
    mend.add_argument("--chains", type=int, default=32, help="the search's chains (32)")
    mend.add_argument("--steps", type=int, default=400, help="each chain's steps (400)")
    mend.add_argument(
        "--simulations",
        type=int,
        default=100_000,
        help="crude Monte Carlo runs of the failure rate before and after (100,000)",
    )
    mend.add_argument(
        "--blocks",
        type=int,
        default=1000,
        help="blocks of the certificate before and after; 0 certifies neither (1,000)",
    )
    mend.add_argument(
        "--block-size", type=int, default=1000, help="the certificate's block size (1,000)"
    )
    mend.add_argument(
        "--out",
        required=True,
        help="folder for repair.json, the repaired design.json and the checkpoint repair.npz "
        "(an interrupted repair given the same folder resumes)",
    )
    mend.set_defaults(handler=command_repair)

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


def _option_name(args: argparse.Namespace, setting: str) -> str:
    """What the user called a setting: its option where it came from the command line."""
    if args.command in ("run", "ablate"):
        if setting in RUN_SETTINGS:
            given = getattr(args, setting, None) is not None
            return "--" + setting.replace("_", "-") if given else setting
        # Else from --config (whose errors name the file) or RunConfig's default.
        return {"out": "--out", "options": "--option"}.get(setting, setting)
    if args.command in FIT_COMMANDS:
        setting = FIT_OPTIONS.get(setting, setting)
    return "--" + setting.replace("_", "-")


def _error_message(args: argparse.Namespace, error: ValueError) -> str:
    """The error in one line; a refused setting named as the option the user gave."""
    settings = sys.modules.get("assay.run_settings")  # loaded wherever a SettingError is
    if settings is not None and isinstance(error, settings.SettingError):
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
