"""How certification time scales with the number of blocks and with devices, on the AGV case.

- Certificates of the corrected AGV design at 100, 1,000 and 10,000 blocks of 1,000 runs (a
  fifth more held out): the block maxima, the chunk compiled beforehand, which should take a
  time linear in the blocks (target: seconds per block at 12,000 blocks within 10% of that at
  1,200), and the certificate's fit and checks apart (`assay.certify` resumed from the stored
  maxima). The calibration cache starts empty (a fresh directory), so the first fit at each
  block count includes the bootstrap that count needs once per machine (`assay._disk_cache`);
  the same certificate resumed again gives the fit and checks with the calibration cached.
- Block maxima of 1,000 x 1,000 runs on one device (a child process, since the device count is
  fixed when JAX starts) against this process's devices (target: at least 1.8x on 2).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import jax

from assay.cases import agv
from assay.certify.certificate import certify
from assay.problem import DesignProblem
from benchmarks._timing import on_one_device
from benchmarks.bench_agv import _maxima_seconds

Row = tuple[str, float, str]
BLOCKS = (100, 1000, 10000)
BLOCK_SIZE = 1000
METRIC = "max_estimation_error"


def _fit_seconds(problem: DesignProblem, blocks: int, store: Path) -> float:
    """Seconds of the certificate of `blocks` blocks (a fifth more held out) resumed from the
    maxima in `store`: its fit, bounds and checks."""
    began = time.perf_counter()
    certify(
        problem,
        problem.design,
        key=jax.random.key(0),
        metric=METRIC,
        blocks=blocks,
        holdout=blocks // 5,
        block_size=BLOCK_SIZE,
        store=store,
    )
    return time.perf_counter() - began


def _one_device_maxima_seconds() -> float:
    figures = on_one_device(
        "import jax, json; jax.config.update('jax_enable_x64', True); "
        "from benchmarks import bench_agv as b; "
        "print(json.dumps({'devices': len(jax.devices()), 'seconds': b._maxima_seconds(1000)[0]}))"
    )
    return float(figures["seconds"])


def rows() -> list[Row]:
    """Benchmark rows `(name, value, unit)`."""
    devices = len(jax.devices())
    result: list[Row] = []
    per_thousand = {}
    previous = os.environ.get("ASSAY_CACHE_DIR")
    with tempfile.TemporaryDirectory() as cache:
        os.environ["ASSAY_CACHE_DIR"] = cache
        try:
            problem = agv.problem("corrected")
            for blocks in BLOCKS:
                simulated = blocks + blocks // 5
                store = Path(cache) / f"maxima-{blocks}.npz"
                sampling = _maxima_seconds(simulated, store=store)[0]
                per_thousand[blocks] = sampling / simulated * 1000
                calibrating = _fit_seconds(problem, blocks, store)
                cached = _fit_seconds(problem, blocks, store)
                result += [
                    (f"{simulated} blocks: block maxima", sampling, "s"),
                    (
                        f"{simulated} blocks: block maxima per 1,000 blocks",
                        per_thousand[blocks],
                        "s",
                    ),
                    (
                        f"certify {blocks} (+{blocks // 5}): fit and checks, calibrating",
                        calibrating,
                        "s",
                    ),
                    (
                        f"certify {blocks} (+{blocks // 5}): the same, calibration cached",
                        cached,
                        "s",
                    ),
                ]
        finally:
            if previous is None:
                os.environ.pop("ASSAY_CACHE_DIR", None)
            else:
                os.environ["ASSAY_CACHE_DIR"] = previous
    many = _maxima_seconds(1000)[0]
    one = _one_device_maxima_seconds()
    return [
        *result,
        (
            "block maxima per block, 12,000 / 1,200 blocks",
            per_thousand[10000] / per_thousand[1000],
            "ratio",
        ),
        (f"block maxima 1000 x 1000, {devices} devices", many, "s"),
        ("block maxima 1000 x 1000, 1 device (baseline)", one, "s"),
        (f"speed-up from {devices} devices", one / many, "ratio"),
    ]
