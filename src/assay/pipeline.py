"""The main job, written once for every case: optimize, certify before and after, summarize, plot.

`run` and `ablate` take a `RunConfig`, which is what `assay run --config run.toml` reads and what
every run directory stores as `config.toml`, so a run can be reproduced from its directory.
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import logging
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from assay._io import atomic_write_bytes, atomic_write_json
from assay._keys import CERTIFY, FIGURES, FIT, SENSITIVITY, optimization_key
from assay.cases import case_module, load_problem
from assay.certify.certificate import Certificate, certify, sensitivity
from assay.optimize import optimize
from assay.problem import DesignProblem
from assay.report.html import write_report
from assay.runs import now, versions, write_optimization

logger = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything that decides what a run computes.

    Attributes:
        case: a built-in case name or `path/to/file.py:factory`.
        options: keyword options for the case's factory (e.g. `{"variant": "paper"}`).
        samples: the optimization's sample set size N.
        variance_weight: λ.
        method: the optimization method.
        gradient: "ad" or "fd".
        seed: the seed every stage's key derives from.
        max_iterations: the optimizer's iteration limit.
        metric: the metric to certify (None: the case's `CERTIFY_METRIC`, else "cost").
        blocks: block maxima to fit.
        block_size: simulations per block.
        holdout: further blocks for the soundness test, never used in the fit.
        precision: "double" or "single": the precision certification simulates in.
        fit: "mle" or "bayes".
        content: fraction of blocks the bound covers.
        confidence: confidence of the bound.
    """

    case: str = "agv"
    options: dict[str, Any] = dataclasses.field(default_factory=dict)
    samples: int = 512
    variance_weight: float = 0.1
    method: str = "L-BFGS-B"
    gradient: str = "ad"
    seed: int = 0
    max_iterations: int = 100
    metric: str | None = None
    blocks: int = 1000
    block_size: int = 1000
    holdout: int = 200
    precision: str = "double"
    fit: str = "mle"
    content: float = 0.97
    confidence: float = 0.97

    def __post_init__(self) -> None:
        if self.precision not in ("double", "single"):
            raise ValueError(
                f'precision must be "double" or "single" (float32 certification), '
                f"got {self.precision!r}"
            )

    def to_toml(self) -> str:
        """The configuration as TOML text that `RunConfig.from_toml` reads back."""
        lines = []
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name == "options" or value is None:
                continue
            lines.append(f"{field.name} = {_toml_value(value)}")
        lines.append("")
        lines.append("[options]")
        lines.extend(f"{name} = {_toml_value(value)}" for name, value in self.options.items())
        return "\n".join(lines) + "\n"

    @classmethod
    def from_toml(cls, path: str | Path) -> RunConfig:
        """Read a configuration file; unknown keys are an error that lists the known ones."""
        path = Path(path)
        if path.is_dir():
            path = path / "config.toml"
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ValueError(f"configuration file {path} does not exist") from None
        except tomllib.TOMLDecodeError as error:
            raise ValueError(f"{path} is not valid TOML: {error}") from None
        known = {field.name for field in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{path}: unknown setting(s) {unknown}; known: {sorted(known)}")
        return cls(**data)

    def problem(self) -> DesignProblem:
        """The design problem this configuration names."""
        return load_problem(self.case, **self.options)

    def _case_attribute(self, name: str, default: Any) -> Any:
        return getattr(case_module(self.case), name, default)

    def certified_metric(self) -> str:
        """The metric to certify: the configured one, or the case's own `CERTIFY_METRIC`."""
        if self.metric is not None:
            return self.metric
        return str(self._case_attribute("CERTIFY_METRIC", "cost"))

    def sensitivity_study(self) -> dict[str, Any] | None:
        """The case's `SENSITIVITY` study ({"vary": names, "nominal": values}), if it has one."""
        return self._case_attribute("SENSITIVITY", None)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    raise ValueError(f"cannot write {value!r} to a TOML configuration")


def run(
    config: RunConfig,
    out: str | Path,
    progress: Callable[[str, int, int], None] | None = None,
    executor: Any = None,
) -> dict[str, Any]:
    """Optimize the design, certify the initial and the optimized one, and write a run directory.

    The directory gets `config.toml`, `design.json`, `history.csv`, `optimize.json`,
    `certificate-initial.json`, `certificate-optimized.json`, `summary.json`, figures and
    `report.html`. Every
    stage saves as it goes (the optimizer's checkpoint, the block maxima), so running again with
    the same directory resumes an interrupted run.

    `executor` (an `assay.executors` executor, None: this process) is where the
    certification's blocks are simulated; the numbers do not depend on it.

    Returns:
        The summary: `initial` and `optimized` (mean, variance, bound), `improvement` (initial
        bound / optimized bound) and `timings` (compile, optimize, certify, in seconds).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "config.toml", config.to_toml().encode())
    problem = config.problem()
    key = jax.random.key(config.seed)
    metric = config.certified_metric()
    problem.metric(metric)

    result = optimize(
        problem,
        key=optimization_key(config.seed),
        samples=config.samples,
        variance_weight=config.variance_weight,
        method=config.method,
        gradient=config.gradient,
        max_iterations=config.max_iterations,
        checkpoint=out / "optimize-checkpoint.npz",
    )
    write_optimization(out, problem, result, config.case, config.options)
    if result.status == "interrupted":
        raise KeyboardInterrupt

    started = time.perf_counter()
    # What every certificate of the run shares: sizes, fit, precision and where blocks run.
    common: dict[str, Any] = dict(
        metric=metric,
        blocks=config.blocks,
        block_size=config.block_size,
        holdout=config.holdout,
        precision=config.precision,
        method=config.fit,
        content=config.content,
        confidence=config.confidence,
        fit_key=jax.random.fold_in(key, FIT),
        executor=executor,
        problem_spec=(config.case, config.options),
    )
    certificates = {}
    for label, design in [("initial", problem.design), ("optimized", result.design)]:
        logger.info("certifying the %s design: %s", label, metric)
        certificates[label] = certify(
            problem,
            design,
            key=jax.random.fold_in(key, CERTIFY),
            store=out / f"maxima-{label}.npz",
            progress=_stage_progress(progress, f"certify {label}"),
            **common,
        )
        certificates[label].save(out / f"certificate-{label}.json")
    study = config.sensitivity_study()
    if study is not None:
        logger.info("sensitivity of the optimized design to %s", ", ".join(study["vary"]))
        certificates["sensitivity"] = sensitivity(
            problem,
            result.design,
            key=jax.random.fold_in(key, SENSITIVITY),
            vary=study["vary"],
            nominal=study.get("nominal"),
            store=out / "maxima-sensitivity.npz",
            progress=_stage_progress(progress, "sensitivity"),
            **common,
        )
        certificates["sensitivity"].save(out / "certificate-sensitivity.json")
    certify_time = time.perf_counter() - started

    summary = _summary(config, result, certificates, metric, certify_time)
    atomic_write_json(out / "summary.json", summary)
    write_figures(config, problem, {"initial": problem.design, "optimized": result.design}, out)
    write_report(out)
    return summary


def _stage_progress(
    progress: Callable[[str, int, int], None] | None, stage: str
) -> Callable[[int, int], None] | None:
    if progress is None:
        return None
    return lambda done, total: progress(stage, done, total)


def _summary(
    config: RunConfig,
    result: Any,
    certificates: dict[str, Certificate],
    metric: str,
    certify_time: float,
) -> dict[str, Any]:
    initial, optimized = certificates["initial"].bound, certificates["optimized"].bound
    improvement = (
        initial / optimized
        if initial is not None and optimized not in (None, 0.0) and np.isfinite(initial)
        else None
    )
    return {
        "case": config.case,
        "options": config.options,
        "metric": metric,
        "initial": {
            "mean": result.initial_mean,
            "variance": result.initial_variance,
            "bound": initial,
        },
        "optimized": {"mean": result.mean, "variance": result.variance, "bound": optimized},
        "improvement": improvement,
        **(
            {
                "sensitivity": {
                    "bound": certificates["sensitivity"].bound,
                    "vary": certificates["sensitivity"].vary,
                }
            }
            if "sensitivity" in certificates
            else {}
        ),
        "statements": {label: c.statement for label, c in certificates.items()},
        "optimization": {
            "status": result.status,
            "iterations": result.iterations,
            "evaluations": result.evaluations,
        },
        "timings": {
            "compile": result.compile_time,
            "optimize": result.run_time,
            "certify": certify_time,
        },
        "provenance": {"versions": versions(), "time": now()},
    }


def write_figures(
    config: RunConfig, problem: DesignProblem, designs: dict[str, Any], out: Path
) -> list[Path]:
    """The case's own figures (its `figures` hook) and the certificates' CDFs, as PNG files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from assay.report.figures import plot_cdf_comparison, plot_certificate_cdf

    folder = out / "figures"
    folder.mkdir(exist_ok=True)
    written = []
    certificates = {
        label: Certificate.load(out / f"certificate-{label}.json")
        for label in designs
        if (out / f"certificate-{label}.json").exists()
    }
    figures = {}
    if certificates:
        figures["certificate-cdf.png"] = plot_cdf_comparison(certificates)
    if (out / "certificate-sensitivity.json").exists():
        figures["sensitivity-cdf.png"] = plot_certificate_cdf(
            Certificate.load(out / "certificate-sensitivity.json")
        )
    hook = getattr(case_module(config.case), "figures", None)
    if hook is not None:
        key = jax.random.fold_in(jax.random.key(config.seed), FIGURES)
        figures.update(hook(problem, designs, key, **_options_taken(hook, config.options)))
    for name, figure in figures.items():
        path = folder / name
        figure.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(figure)
        written.append(path)
    return written


def _options_taken(function: Callable[..., Any], options: dict[str, Any]) -> dict[str, Any]:
    """The case options a hook names (a figures hook takes the ones it needs, e.g. the variant)."""
    parameters = inspect.signature(function).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()):
        return dict(options)
    return {name: value for name, value in options.items() if name in parameters}


def ablate(config: RunConfig, out: str | Path, executor: Any = None) -> list[dict[str, Any]]:
    """Re-solve with FD instead of AD, and with λ = 0 instead of λ, on the same sample set.

    The three optimizations are tasks of `executor` (None: one after another in this process).
    Each finished run is added to `ablation.json` in `out` at once, and, in this process, each
    run saves its evaluations after every iteration in `out/checkpoints/`: calling `ablate`
    again with the same configuration (after Ctrl-C, say) keeps the finished runs and resumes
    the unfinished one where it stopped. The checkpoints are removed once all three are done.

    Returns:
        One row per run (label, gradient, variance weight, mean, variance, wall time,
        evaluations, iterations, status), also written to `ablation.json` in `out`.
    """
    from assay.executors import LocalExecutor
    from assay.sweep import optimization_task

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    config.problem()  # a bad case or option fails here, before any task runs
    variants = [
        (f"AD, λ = {config.variance_weight:g}", "ad", config.variance_weight),
        (f"FD, λ = {config.variance_weight:g}", "fd", config.variance_weight),
        ("AD, λ = 0", "ad", 0.0),
    ]
    identity = config.to_toml()
    path = out / "ablation.json"
    finished = _finished_ablation_rows(path, identity)
    if finished:
        logger.info("ablation: %d of %d runs resumed from %s", len(finished), len(variants), path)
    local = executor is None or isinstance(executor, LocalExecutor)
    checkpoints = out / "checkpoints"
    settings = {
        "samples": config.samples,
        "method": config.method,
        "max_iterations": config.max_iterations,
    }
    todo = [variant for variant in variants if variant[0] not in finished]
    items = []
    for label, gradient, weight in todo:
        logger.info("ablation: %s", label)
        task_settings: dict[str, Any] = {
            **settings,
            "gradient": gradient,
            "variance_weight": weight,
        }
        if local:
            checkpoints.mkdir(exist_ok=True)
            task_settings["checkpoint"] = checkpoints / _checkpoint_name(identity, label)
        items.append((config.case, config.options, config.seed, task_settings))

    def rows_in_order() -> list[dict[str, Any]]:
        return [finished[label] for label, _, _ in variants if label in finished]

    def keep(index: int, result: Any) -> None:
        label, gradient, weight = todo[index]
        finished[label] = {
            "run": label,
            "gradient": gradient,
            "variance_weight": weight,
            "mean": result.mean,
            "variance": result.variance,
            "wall_time": result.time,
            "evaluations": result.evaluations,
            "iterations": result.iterations,
            "status": result.status,
        }
        atomic_write_json(path, {"config": identity, "rows": rows_in_order()})

    if items:
        (executor or LocalExecutor()).map(optimization_task, items, keep)
    for label, _, _ in variants:
        (checkpoints / _checkpoint_name(identity, label)).unlink(missing_ok=True)
    if checkpoints.is_dir() and not any(checkpoints.iterdir()):
        checkpoints.rmdir()
    return rows_in_order()


def _checkpoint_name(identity: str, label: str) -> str:
    """One checkpoint file per configuration and ablation run."""
    digest = hashlib.sha256(f"{identity}\n{label}".encode()).hexdigest()[:12]
    return f"ablation-{digest}.npz"


def _finished_ablation_rows(path: Path, identity: str) -> dict[str, dict[str, Any]]:
    """The rows of an earlier ablation with this configuration, by run label (none if the file
    is absent or belongs to another configuration)."""
    if not path.exists():
        return {}
    try:
        saved = json.loads(path.read_text())
        rows = saved["rows"]
        same = saved["config"] == identity
    except (OSError, ValueError, KeyError, TypeError):
        raise ValueError(f"cannot read {path}; delete it to start the ablation afresh") from None
    if not same:
        logger.info("ablation: %s belongs to another configuration; starting afresh", path)
        return {}
    return {row["run"]: row for row in rows}
