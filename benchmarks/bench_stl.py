"""What an STL requirement costs a certification (issue target: at most 10% more).

Block maxima of 1,000 x 1,000 AGV runs (corrected variant, initial design, both cores, once the
chunk is compiled) of the metric "requirement" (`agv.REQUIREMENT`, a two-level formula over the
61 samples of a run), beside the plain metric "max_estimation_error" measured in the same run;
and the robustness alone, on a million precomputed traces' signals.
"""

from __future__ import annotations

import jax

from assay import stl
from assay.cases import agv
from benchmarks._timing import best_of
from benchmarks.bench_agv import _maxima_seconds

TRACES = 100_000


def _robustness_seconds_per_million() -> float:
    """The exact robustness of the AGV requirement on 100,000 random signal traces, per million."""
    formula = stl.parse(agv.REQUIREMENT)
    keys = jax.random.split(jax.random.key(0), 2)
    signals = {
        "clearance": jax.random.uniform(keys[0], (TRACES, agv.STEPS + 1)),
        "goal_distance": jax.random.uniform(keys[1], (TRACES, agv.STEPS + 1)),
    }
    function = jax.jit(lambda s: stl.robustness(formula, s, agv.DT))
    return best_of(lambda: function(signals), repeats=5) * 1e6 / TRACES


def rows() -> list[tuple[str, float, str]]:
    plain, _ = _maxima_seconds(1000)
    requirement, _ = _maxima_seconds(1000, metric="requirement")
    alone = _robustness_seconds_per_million()
    return [
        ("block maxima 1000 x 1000, max_estimation_error (baseline)", plain, "s"),
        ("block maxima 1000 x 1000, requirement (agv.REQUIREMENT)", requirement, "s"),
        ("requirement / plain metric", requirement / plain, "ratio"),
        ("robustness alone, per million traces of 61 samples", alone, "s"),
    ]
