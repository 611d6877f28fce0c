"""How a run's optimized design fails: what `assay run --falsify T` adds to a run directory.

`write_failure` studies the failures of the optimized design, runs whose certified metric is
above the threshold T (`RunConfig.falsify`), with the two questions of `assay.failure`:

- how likely a failure is: crude Monte Carlo over `FAILURE_RUNS` runs, with its exact
  (Clopper-Pearson) 95% interval (`failure_probability(method="mc")`);
- how the design fails: a failure-mode search (`falsify`, MALA with its default chains and
  steps), whose failing draws and modes are saved in `failure/` (`FailureModes.save`).

Both draw from `assay._keys.failure_key(seed)`, so `assay failure-probability CASE --design
RUN/design.json --threshold T --simulations 100000 --seed s` and `assay falsify ...` with the
same seed give the run's numbers again. The figures: the case's `run_figure` of each of the
`MODES_DRAWN` most likely modes' representative draws (`failure/mode-K.png`), and the failing
draws against `PRIOR_DRAWS` prior draws (from `figures_key(seed)`) for each exogenous quantity
(`failure/draws.png`, `assay.report.failure_figures`). `failure.json` records it all for the
report's section "How it fails".

A run directory that holds this study already (the same metric, threshold and seed about the
same design and problem: `failure.json`'s `study`, with its figures and `failure/`) is read
back, not studied again, so a resumed or repeated run does not search twice.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from assay import _keys
from assay._io import atomic_write_json
from assay._types import Design
from assay.cases import load_case
from assay.failure import failure_probability, falsify
from assay.fingerprint import design_hash, problem_fingerprint
from assay.problem import DesignProblem
from assay.run_config import RunConfig
from assay.run_figures import hook_options

__all__ = ["FAILURE_RUNS", "MODES_DRAWN", "PRIOR_DRAWS", "write_failure"]

logger = logging.getLogger(__name__)

FAILURE_RUNS = 100_000
"""The crude Monte Carlo runs of the failure rate."""

MODES_DRAWN = 4
"""How many failure modes (the likeliest) get a figure of their representative run."""

PRIOR_DRAWS = 4_000
"""The prior draws that the failing draws are set against in failure/draws.png."""

_SEARCH_SUMMARY = ("method", "failures", "simulations", "chains", "steps")
"""The fields of the failure-mode search that failure.json keeps beside its modes."""


def write_failure(
    config: RunConfig, problem: DesignProblem, design: Design, out: Path
) -> dict[str, Any]:
    """Study how `design` fails above `config.falsify` and write it into the run directory.

    Writes `failure.json` (the threshold, the metric, the failure rate with its interval as
    `FailureProbability.to_dict()`, the search's summary and its modes without their
    representative draws, and the figures' files), `failure/failing_draws.npz`,
    `failure/failure_modes.json` (the whole search, representative draws included) and the
    figures.

    Returns:
        What `failure.json` holds.

    Raises:
        ValueError: `config.falsify` is None, or a run's metric is not finite.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from assay.report.failure_figures import plot_failing_draws

    if config.falsify is None:
        raise ValueError("write_failure needs a threshold: set falsify in the run's config")
    question: dict[str, Any] = dict(
        key=_keys.failure_key(config.seed),
        metric=config.certified_metric(),
        threshold=float(config.falsify),
    )
    study = {
        "metric": question["metric"],
        "threshold": question["threshold"],
        "seed": config.seed,
        "design": design_hash(problem, design),
        "problem": problem_fingerprint(problem)["digest"],
    }
    saved = _saved_study(out, study)
    if saved is not None:
        logger.info("how the optimized design fails: %s holds this study already", out)
        return saved
    logger.info("how the optimized design fails: %s > %g", question["metric"], config.falsify)
    rate = failure_probability(problem, design, **question, simulations=FAILURE_RUNS)
    found = falsify(problem, design, **question)
    folder = out / "failure"
    found.save(folder)
    figures: list[str] = []
    hook = load_case(config.case).run_figure
    if hook is not None:
        for rank, mode in enumerate(found.modes[:MODES_DRAWN], start=1):
            figure = hook(
                problem, design, mode.representative, **hook_options(hook, config.options)
            )
            name = f"failure/mode-{rank}.png"
            figure.savefig(out / name, dpi=110, bbox_inches="tight")
            plt.close(figure)
            figures.append(name)
    draws_figure = None
    varying = [name for name in problem.exogenous if name not in problem.frozen]
    if found.failures and varying:
        prior = problem.sample_exogenous(_keys.figures_key(config.seed), PRIOR_DRAWS)
        figure = plot_failing_draws(
            {name: np.asarray(prior[name]) for name in varying},
            {name: found.exogenous[name] for name in varying},
            f"{question['metric']} > {config.falsify:g}: failing draws against the prior",
        )
        draws_figure = "failure/draws.png"
        figure.savefig(out / draws_figure, dpi=110, bbox_inches="tight")
        plt.close(figure)
    search = found.to_dict()
    # The modes without their representative draws, which failure/failure_modes.json holds.
    modes = [{k: v for k, v in mode.items() if k != "representative"} for mode in search["modes"]]
    record = {
        "metric": question["metric"],
        "threshold": question["threshold"],
        "study": study,
        "probability": rate.to_dict(),
        "search": {
            **{name: search[name] for name in _SEARCH_SUMMARY},
            "modes": modes,
        },
        "mode_figures": figures,
        "draws_figure": draws_figure,
    }
    atomic_write_json(out / "failure.json", record)
    return record


def _saved_study(out: Path, study: dict[str, Any]) -> dict[str, Any] | None:
    """The failure.json of a finished study of the same question about the same design and
    problem (a resumed run), else None: what is missing or differs is studied afresh."""
    path = out / "failure.json"
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("study") != study:
        return None
    files = [*record.get("mode_figures", []), record.get("draws_figure")]
    if not all((out / name).is_file() for name in files if name is not None):
        return None
    if not (out / "failure" / "failure_modes.json").is_file():
        return None
    return record
