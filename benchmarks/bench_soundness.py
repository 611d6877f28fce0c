"""Timings of the stated bound's calibration and of the coverage battery (issue #18).

The calibration of the GEV bound's critical value is a parametric bootstrap of 1,000 refits per
shape on the grid, computed once per process for each number of maxima; a certificate needs the
shapes of its fit's confidence interval, a full battery every shape at 100, 200 and 1,000
maxima. The figures: one grid shape at each of those sizes (cold), the quick battery from a cold
calibration, and the full battery's 126 cells with the calibration they need included
(`ASSAY_BENCH_FULL_BATTERY=1`; it takes minutes, so it is off by default).
"""

import os

import jax

from assay.certify import rules
from assay.certify.coverage import BATTERIES, run_battery
from benchmarks._timing import seconds


def _cold() -> None:
    rules._grid_roots.cache_clear()


def rows() -> list[tuple[str, float, str]]:
    """Figures: calibration per shape once compiled (s), the quick battery and optionally the
    full one from a cold calibration (s)."""
    out = []
    for n in (100, 200, 1000):
        rules.calibrated_crit(0.0, 0.0, n, 0.97, 0.97)  # warm-up: compiles this size's fits
        _cold()
        time = seconds(lambda n=n: rules.calibrated_crit(0.1, 0.0, n, 0.97, 0.97))
        out.append((f"calibration of one shape, {n} maxima (1,000 refits)", time, "s"))
    _cold()
    parents, sizes, counts, repetitions = BATTERIES["quick"]
    cells = len(parents) * len(sizes) * len(counts)
    time = seconds(lambda: run_battery("quick", key=jax.random.key(0)))
    out.append((f"quick battery, {cells} cells x {repetitions} certificates, cold", time, "s"))
    if os.environ.get("ASSAY_BENCH_FULL_BATTERY") == "1":
        _cold()
        parents, sizes, counts, repetitions = BATTERIES["full"]
        cells = len(parents) * len(sizes) * len(counts)
        time = seconds(lambda: run_battery("full", key=jax.random.key(0)))
        out.append((f"full battery, {cells} cells x {repetitions} certificates, cold", time, "s"))
    return out


if __name__ == "__main__":
    for name, value, unit in rows():
        print(f"{name:60s} {value:10.3f} {unit}")
