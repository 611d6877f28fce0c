"""What a run draws once its certificates are saved: the worst runs and the figures.

`write_worst_runs` re-simulates each certificate's worst blocks from its stored maxima (nothing
is sampled again) and draws them with the case's `run_figure`; `write_figures` draws the case's
own figures, the certificates' CDFs and, for a certified STL requirement, its robustness.
Both read what `assay.pipeline.run` wrote to the run directory.
"""

from __future__ import annotations

import inspect
import logging
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from assay import _keys
from assay._io import atomic_write_json
from assay.cases import load_case
from assay.certify.certificate import Certificate
from assay.problem import DesignProblem
from assay.run_config import RunConfig
from assay.stl import Requirement

__all__ = ["ROBUSTNESS_RUNS", "WORST_RUNS", "hook_options", "write_figures", "write_worst_runs"]

logger = logging.getLogger(__name__)


WORST_RUNS = 5
"""How many worst runs of each certificate `write_worst_runs` keeps."""


def write_worst_runs(
    config: RunConfig, problem: DesignProblem, designs: Mapping[str, Any], out: Path
) -> Path:
    """The worst runs of each certificate in `out`, in `worst_runs.json`, with their figures.

    For each `certificate-LABEL.json` whose design is in `designs`, the block maxima are read
    back from `maxima-LABEL.npz` (nothing is sampled again) and the `WORST_RUNS` worst blocks
    re-simulated (`assay.certify.worst.worst_runs`). `worst_runs.json` maps each label to
    `WorstRuns.to_dict()` plus `"figures"`, the files (relative to `out`) of the worst runs'
    figures: when the case has a `Case.run_figure(problem, design, exogenous, **options)`
    (one run's draws, without a batch axis, to a matplotlib Figure; it gets the case options
    it names), `worst_runs/LABEL-RANK.png` for each worst run of a worst-case certificate
    (rank 1 is the worst; a sensitivity certificate's worst runs are pairs, which the hook
    does not draw), and `worst_runs/LABEL-challenge.png` (`"challenge_figure"`) of the run
    that refuted the certificate's end point, when its challenge found one. A certificate
    whose worst runs cannot be found (its store is gone, or re-simulating does not give its
    maxima: blocks run on another platform, say) gets `{"error": reason}` instead, and a
    warning is logged; the run goes on.

    Returns:
        The path of `worst_runs.json`.

    Example:
        >>> config = RunConfig.from_toml("runs/toy")  # doctest: +SKIP
        >>> write_worst_runs(config, config.problem(), designs, Path("runs/toy"))  # doctest: +SKIP
        PosixPath('runs/toy/worst_runs.json')
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from assay.certify.sampling import block_maxima, slope_maxima
    from assay.certify.worst import worst_runs

    hook = load_case(config.case).run_figure
    record: dict[str, Any] = {}
    for label, design in designs.items():
        path = out / f"certificate-{label}.json"
        if not path.exists():
            continue
        certificate = Certificate.load(path)
        store = out / f"maxima-{label}.npz"
        sampled: dict[str, Any] = dict(
            metric=certificate.metric,
            blocks=certificate.blocks + certificate.holdout,
            block_size=certificate.block_size,
            store=store,
            precision=config.precision,
        )
        nominal = None
        try:
            if not store.exists():
                raise ValueError(f"its block maxima store {store.name} is missing")
            if certificate.kind == "sensitivity":
                key = _keys.sensitivity_key(config.seed)
                study = config.sensitivity_study()
                nominal = study.nominal if study is not None else None
                sample = slope_maxima(
                    problem, design, key=key, vary=certificate.vary, nominal=nominal, **sampled
                )
            else:
                key = _keys.certification_key(config.seed)
                sample = block_maxima(problem, design, key=key, **sampled)
            worst = worst_runs(problem, design, key, sample, WORST_RUNS, nominal=nominal)
        except ValueError as error:
            logger.warning("no worst runs for the %s certificate: %s", label, error)
            record[label] = {"error": str(error)}
            continue
        names = []
        if hook is not None and worst.kind == "worst-case":
            (out / "worst_runs").mkdir(exist_ok=True)
            for rank in range(1, worst.count + 1):
                figure = hook(
                    problem, design, worst.draws(rank - 1), **hook_options(hook, config.options)
                )
                name = f"worst_runs/{label}-{rank}.png"
                figure.savefig(out / name, dpi=110, bbox_inches="tight")
                plt.close(figure)
                names.append(name)
        record[label] = {**worst.to_dict(), "figures": names}
        found = certificate.challenge
        if hook is not None and found is not None and found.refuted and worst.kind == "worst-case":
            (out / "worst_runs").mkdir(exist_ok=True)
            figure = hook(problem, design, found.worst_draw, **hook_options(hook, config.options))
            name = f"worst_runs/{label}-challenge.png"
            figure.savefig(out / name, dpi=110, bbox_inches="tight")
            plt.close(figure)
            record[label]["challenge_figure"] = name
    atomic_write_json(out / "worst_runs.json", record)
    return out / "worst_runs.json"


ROBUSTNESS_RUNS = 4000
"""Runs per design in the histogram of a certified requirement's robustness (requirement.png)."""


def write_figures(
    config: RunConfig, problem: DesignProblem, designs: dict[str, Any], out: Path
) -> list[Path]:
    """The case's own figures (`Case.figures`) and the certificates' CDFs, as PNG files; where
    the certified metric is an STL requirement (`RunConfig.spec`), the histogram of its
    robustness over `ROBUSTNESS_RUNS` runs of each design with the certified worst case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from assay.report.figures import plot_cdf_comparison, plot_certificate_cdf, plot_robustness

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
    metric = config.certified_metric()
    requirement = getattr(problem.metric(metric), "__self__", None)
    if isinstance(requirement, Requirement):
        phis = problem.sample_exogenous(_keys.figures_key(config.seed), ROBUSTNESS_RUNS)
        robustness = {
            label: -np.asarray(problem.evaluate(design, phis, metric, chunk_size=1000))
            for label, design in designs.items()
        }
        figures["requirement.png"] = plot_robustness(robustness, certificates, requirement.text)
    hook = load_case(config.case).figures
    if hook is not None:
        key = _keys.figures_key(config.seed)
        figures.update(hook(problem, designs, key, **hook_options(hook, config.options)))
    for name, figure in figures.items():
        path = folder / name
        figure.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(figure)
        written.append(path)
    return written


def hook_options(function: Callable[..., Any], options: dict[str, Any]) -> dict[str, Any]:
    """The case options a hook names (a figures hook takes the ones it needs, e.g. the variant)."""
    parameters = inspect.signature(function).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()):
        return dict(options)
    return {name: value for name, value in options.items() if name in parameters}
