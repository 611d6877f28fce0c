"""The main job, written once for every case: optimize, certify before and after, summarize, plot.

`run` and `ablate` (`assay.ablation`) take a `RunConfig` (`assay.run_config`), which is what
`assay run --config run.toml` reads and what every run directory stores as `config.toml`, so a
run can be reproduced from its directory.

Every setting is checked before any work starts: its value when the `RunConfig` is made
(`check_settings`, `assay.run_settings`, which the command line also uses for the settings of
its other commands), the problem, the metric and the run directory in `RunConfig.validate`,
which `run` and `ablate` call first, so a refused run writes nothing. A setting that is not
allowed raises `SettingError`, a `ValueError` that names the setting and what it allows.

The optimized design's certificate and the sensitivity certificate, where they state an end
point, are challenged by a failure-mode search above it (`assay.challenge`, on
`challenge_key(seed)`; over pairs of runs for the sensitivity) unless `RunConfig.challenge` is
false; a certificate saved by an earlier invocation with the same block maxima keeps its
challenge, so a resumed run does not search again. With `RunConfig.falsify = T`, the run also
studies how the optimized design fails above T (`assay.run_failure`, which reads a finished
study back the same way). Once its certificates are saved, a run writes its worst runs and
figures (`assay.run_figures`) and its report.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from assay import _keys
from assay._io import atomic_write_bytes, atomic_write_json
from assay._provenance import now, versions
from assay.ablation import ablate
from assay.candidates import (
    SCREEN_BLOCKS,
    lowest_bound,
    screen_candidates,
    stage_progress,
    winning_result,
)
from assay.certify.certificate import Certificate, certify, sensitivity
from assay.failure import challenge
from assay.optimize import OptimizeResult, Status, held_out_figures, optimize
from assay.problem import DesignProblem
from assay.report.html import write_report
from assay.run_config import RunConfig, certificate_options
from assay.run_failure import write_failure
from assay.run_figures import ROBUSTNESS_RUNS, WORST_RUNS, write_figures, write_worst_runs
from assay.run_settings import SettingError, check_output, check_settings
from assay.runs import write_optimization

__all__ = [
    "ROBUSTNESS_RUNS",
    "WORST_RUNS",
    "RunConfig",
    "SettingError",
    "ablate",
    "check_output",
    "check_settings",
    "run",
    "write_figures",
    "write_worst_runs",
]

logger = logging.getLogger(__name__)


def run(
    config: RunConfig,
    out: str | Path,
    progress: Callable[[str, int, int], None] | None = None,
    executor: Any = None,
) -> dict[str, Any]:
    """Optimize the design, certify the initial and the optimized one, and write a run directory.

    The directory gets `config.toml`, `design.json`, `history.csv`, `optimize.json`,
    `certificate-initial.json`, `certificate-optimized.json`, `summary.json` (with the design's
    entry names), `worst_runs.json` (`write_worst_runs`), figures and `report.html`; with
    `config.falsify`, `failure.json` and `failure/` (`assay.run_failure.write_failure`). Every
    stage saves as it goes (the optimizer's checkpoint, the block maxima), so running again with
    the same directory resumes an interrupted run.

    With `config.candidates = M > 1`, the M best distinct optima of the starts are screened
    first (`assay.candidates`: `maxima-candidate-K.npz` and `certificate-candidate-K.json` for
    start K, on the seed's screening key), and the one of lowest screened bound is the
    optimized design: design.json, optimize.json, the figures and the full certificate are
    its. summary.json's `candidates` lists them (start, flat design, objective, mean,
    variance, terms, status, screen size, bound, statement, `winner`); it is empty with
    `candidates = 1`.

    `executor` (an `assay.executors` executor, None: this process) is where the
    certification's blocks are simulated; the numbers do not depend on it.

    Everything is checked first (`RunConfig.validate`): a refused run writes nothing. A
    directory that holds a run of another configuration is refused with what differs
    (`RunConfig.check_matches`). Each stage draws from its own key of the seed (`assay._keys`).

    Returns:
        The summary: `initial` and `optimized` (mean, variance, bound), `improvement` (initial
        bound / optimized bound), `candidates`, `failure` (with `falsify`: the threshold, the
        failure rate's estimate, lower and upper ends, and the modes found) and `timings`
        (compile, optimize and certify, which includes the screening; challenge and failure
        where they ran; in seconds).
    """
    out = Path(out)
    problem = config.validate(out)
    text = config.to_toml()
    stored = out / "config.toml"
    if stored.is_file():
        config.check_matches(stored.read_text(), stored, "a run")
    metric = config.certified_metric()
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "config.toml", text.encode())

    result = optimize(
        problem,
        key=_keys.optimization_key(config.seed),
        samples=config.samples,
        risk=config.objective_risk(),
        method=config.method,
        gradient=config.gradient,
        max_iterations=config.max_iterations,
        starts=config.starts,
        checkpoint=out / "optimize-checkpoint.npz",
    )

    started = time.perf_counter()
    timings: dict[str, float] = {}  # of the stages beyond certification, where they run
    # What every certificate of the run shares: sizes, fit, precision and where blocks run.
    common: dict[str, Any] = dict(
        metric=metric,
        executor=executor,
        problem_spec=config.problem_spec(),
        **certificate_options(config.settings()),
    )
    candidates: list[dict[str, Any]] = []
    if config.candidates > 1 and result.status is not Status.INTERRUPTED:
        result, candidates = _choose_by_certificate(config, problem, result, out, progress, common)
    write_optimization(out, problem, result, config.case, config.options)
    if result.status is Status.INTERRUPTED:
        raise KeyboardInterrupt
    certificates = {}
    for label, design in [("initial", problem.design), ("optimized", result.design)]:
        logger.info("certifying the %s design: %s", label, metric)
        certificates[label] = certify(
            problem,
            design,
            key=_keys.certification_key(config.seed),
            store=out / f"maxima-{label}.npz",
            progress=stage_progress(progress, f"certify {label}"),
            threshold=config.threshold,
            **common,
        )
        if (
            label == "optimized"
            and config.challenge
            and _challengeable(problem, certificates[label])
        ):
            certificates[label] = _challenged(
                out / f"certificate-{label}.json",
                certificates[label],
                timings,
                functools.partial(challenge, problem, design, key=_keys.challenge_key(config.seed)),
            )
        certificates[label].save(out / f"certificate-{label}.json")
    study = config.sensitivity_study()
    if study is not None:
        logger.info("sensitivity of the optimized design to %s", ", ".join(study.vary))
        certificates["sensitivity"] = sensitivity(
            problem,
            result.design,
            key=_keys.sensitivity_key(config.seed),
            vary=study.vary,
            nominal=study.nominal,
            store=out / "maxima-sensitivity.npz",
            progress=stage_progress(progress, "sensitivity"),
            **common,
        )
        if config.challenge and _challengeable(problem, certificates["sensitivity"]):
            certificates["sensitivity"] = _challenged(
                out / "certificate-sensitivity.json",
                certificates["sensitivity"],
                timings,
                functools.partial(
                    challenge,
                    problem,
                    result.design,
                    key=_keys.challenge_key(config.seed),
                    nominal=study.nominal,
                ),
            )
        certificates["sensitivity"].save(out / "certificate-sensitivity.json")
    certify_time = time.perf_counter() - started - timings.get("challenge", 0.0)

    summary = _summary(config, result, certificates, metric, certify_time)
    summary["timings"].update(timings)
    summary["design_names"] = list(problem.entry_names)
    summary["candidates"] = candidates
    if config.falsify is not None:
        started = time.perf_counter()
        failure = write_failure(config, problem, result.design, out)
        summary["failure"] = {
            "threshold": failure["threshold"],
            **{k: failure["probability"][k] for k in ("estimate", "lower", "upper")},
            "modes": len(failure["search"]["modes"]),
        }
        summary["timings"]["failure"] = time.perf_counter() - started
    atomic_write_json(out / "summary.json", summary)
    designs = {"initial": problem.design, "optimized": result.design}
    write_worst_runs(config, problem, {**designs, "sensitivity": result.design}, out)
    write_figures(config, problem, {"initial": problem.design, "optimized": result.design}, out)
    write_report(out)
    return summary


def _choose_by_certificate(
    config: RunConfig,
    problem: DesignProblem,
    result: OptimizeResult,
    out: Path,
    progress: Callable[[str, int, int], None] | None,
    common: dict[str, Any],
) -> tuple[OptimizeResult, list[dict[str, Any]]]:
    """The optimization's result with the optimum of lowest screened bound among the
    `config.candidates` best distinct ones as its design (`assay.candidates`), and the
    candidates as summary.json lists them."""
    screened = screen_candidates(
        problem,
        result,
        config.candidates,
        key=_keys.screening_key(config.seed),
        folder=out,
        progress=progress,
        **{**common, "blocks": min(SCREEN_BLOCKS, config.blocks), "holdout": 0},
    )
    winner = screened[lowest_bound([candidate.bound for candidate in screened])]
    logger.info(
        "start %d has the lowest screened bound of %d candidates: %s",
        winner.start,
        len(screened),
        winner.bound,
    )
    held_out = result.held_out
    flat = np.asarray(problem.flatten(winner.result.design), dtype=np.float64)
    best = np.asarray(problem.flatten(result.design), dtype=np.float64)
    if held_out is not None and not np.array_equal(flat, best):
        # The held-out figures are the best-by-objective optimum's: measure the winner's.
        measured = held_out_figures(
            problem,
            config.objective_risk(),
            _keys.optimization_key(config.seed),
            config.samples,
            None,
            {"optimized": flat},
        )
        held_out = {"initial": held_out["initial"], **measured}
    chosen = winning_result(result, winner.start, held_out=held_out)
    return chosen, [candidate.to_dict(candidate is winner) for candidate in screened]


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
        "risk": result.risk,
        "initial": {
            "mean": result.initial_mean,
            "variance": result.initial_variance,
            "terms": result.initial_terms,
            "bound": initial,
        },
        "optimized": {
            "mean": result.mean,
            "variance": result.variance,
            "terms": result.terms,
            "bound": optimized,
        },
        "held_out": result.held_out,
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
        "challenge": _challenge_summary(certificates["optimized"]),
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


def _challenge_summary(certificate: Certificate) -> dict[str, Any] | None:
    """What the search above the optimized design's end point found (None: not challenged)."""
    found = certificate.challenge
    if found is None:
        return None
    record = found.to_dict()
    return {k: v for k, v in record.items() if k != "worst_draw"}


def _challenged(
    path: Path,
    certificate: Certificate,
    timings: dict[str, float],
    search: Callable[[Certificate], Certificate],
) -> Certificate:
    """`certificate` with the challenge of its end point: the one saved at `path` by an
    earlier invocation of this run when that certificate has the same block maxima (a resumed
    run), else `search(certificate)`, whose time is added to `timings["challenge"]`."""
    if path.is_file():
        try:
            saved = Certificate.load(path)
        except (OSError, ValueError, KeyError, TypeError):
            saved = None
        if (
            saved is not None
            and saved.challenge is not None
            and saved.challenge.threshold == certificate.endpoint_bound
            and np.array_equal(saved.maxima, certificate.maxima)
            and np.array_equal(saved.holdout_maxima, certificate.holdout_maxima)
        ):
            logger.info(
                "the %s certificate's end point was challenged already: %s", saved.kind, path
            )
            return dataclasses.replace(certificate, challenge=saved.challenge)
    logger.info(
        "challenging the %s certificate's end point with a failure search", certificate.kind
    )
    searching = time.perf_counter()
    challenged = search(certificate)
    timings["challenge"] = timings.get("challenge", 0.0) + time.perf_counter() - searching
    return challenged


def _challengeable(problem: DesignProblem, certificate: Certificate) -> bool:
    """Whether `challenge` can search above the certificate's end point: it states one, and the
    problem's names have laws of their own (a joint `sampler` has no density to search)."""
    if not certificate.credibly_bounded or certificate.endpoint_bound is None:
        return False
    if problem.sampler is not None:
        logger.warning(
            "the %s certificate's end point is not challenged: %s draws its exogenous names "
            "jointly (a sampler), and a failure search needs each name's own law",
            certificate.kind,
            problem.name,
        )
        return False
    return True
