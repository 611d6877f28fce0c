"""Writes the golden outputs that `tests/test_golden.py` compares to the bit.

Run it only when a change is meant to move these numbers (a new random-number scheme, a fixed
bug in a simulator, a JAX upgrade that changes the compiled arithmetic), and say in the commit
message why they moved. A refactor must leave them as they are: that is what they are for.

Generate from a clean checkout of the commit whose numbers are to be kept, never from a working
tree that is being edited; the script refuses a checkout whose `src/assay` has uncommitted
changes. From the repository whose `tests/golden/` receives the files:

    PYTHONPATH=/path/to/clean/checkout/src .venv/bin/python tests/golden/regenerate.py

It prints which `assay` it imported. JAX runs as the test suite runs it (the root
`conftest.py`: 64-bit mode, rank promotion an error), on the devices the environment gives
(`XLA_FLAGS` as it is; one CPU device when unset), and the files record that environment.

Three files, floats written by `repr` so that they read back to the same bits and a diff of
them is readable:

- `block_maxima.json`: the block maxima (and top values) of a small certificate of each
  built-in case, its default design, for the metric the case certifies;
- `optimize.json`: a few L-BFGS-B iterations on `toy` and `agv` (the final design as a flat
  float64 vector, and each iteration's objective);
- `fit_gev.json`: the output of `assay fit-gev --json` on the four reference data sets.

The functions below compute each item; the test calls the same functions on the working tree.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import platform
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax

# The test suite's settings (the repository's root conftest.py), before anything computes.
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_enable_x64", True)

import jax.flatten_util  # noqa: E402
import jaxlib  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402

import assay  # noqa: E402
from assay.cases import load_problem  # noqa: E402
from assay.cli import main as assay_command  # noqa: E402

GOLDEN = Path(__file__).resolve().parent
DATA = GOLDEN.parent / "data"
SEED = 0
"""Every item draws from `jax.random.key(SEED)`."""

BLOCK_MAXIMA: dict[str, dict[str, Any]] = {
    "toy": {"metric": "cost", "blocks": 40, "block_size": 200},
    "agv": {"metric": "max_estimation_error", "blocks": 24, "block_size": 100},
    "manipulation": {"metric": "cost", "blocks": 12, "block_size": 16},
}
"""Per case: the metric it certifies (its `Case.certify_metric`, else the cost) and the blocks
(fitted and held out together) of a certificate small enough to run in a few seconds."""

OPTIMIZE: dict[str, dict[str, Any]] = {
    "toy": {"method": "L-BFGS-B", "samples": 64, "max_iterations": 5},
    "agv": {"method": "L-BFGS-B", "samples": 16, "max_iterations": 5},
}
"""Per case: the arguments of `assay.optimize` besides the key (the others at their defaults)."""

FIT_GEV: dict[str, list[str]] = {
    "fremantle": ["--column", "SeaLevel"],
    "glass": ["--negate"],
    "portpirie": ["--column", "SeaLevel"],
    "venice": ["--column", "r1"],
}
"""Per data set `tests/data/NAME.csv`: the options of `assay fit-gev` besides `--json`
(the glass fibres' strengths are fitted negated, as Coles fits them)."""

VOLATILE_FIT_FIELDS: tuple[str, ...] = ()
"""Fields of `assay fit-gev --json` left out of the comparison (times, versions, paths): none,
every field it prints is a number of the fit."""


def environment() -> dict[str, Any]:
    """What the numbers were computed on (starting JAX's backend if nothing has yet)."""
    return {
        "platform": jax.default_backend(),
        "devices": jax.device_count(),
        "x64": bool(jax.config.read("jax_enable_x64")),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "cpu": cpu(),
    }


def cpu() -> str:
    """The processor's model and a digest of its instruction-set flags: XLA compiles for the
    instructions it finds, so another processor may round the same program differently."""
    model, flags = platform.machine(), ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            name, _, value = line.partition(":")
            if name.strip() == "model name" and model == platform.machine():
                model = f"{model} {value.strip()}"
            if name.strip() in ("flags", "Features") and not flags:
                flags = hashlib.sha256(" ".join(sorted(value.split())).encode()).hexdigest()[:12]
    return f"{model} (flags {flags or 'unknown'})"


def block_maxima(case: str) -> dict[str, np.ndarray]:
    """The maxima and top values of `BLOCK_MAXIMA[case]`'s blocks, as `assay.certify`
    samples them (`assay.block_maxima` from block 0)."""
    settings = BLOCK_MAXIMA[case]
    problem = load_problem(case)
    sample = assay.block_maxima(
        problem,
        problem.design,
        key=jax.random.key(SEED),
        metric=settings["metric"],
        blocks=settings["blocks"],
        block_size=settings["block_size"],
    )
    return {"maxima": np.asarray(sample.maxima), "top": np.asarray(sample.top)}


def optimization(case: str) -> dict[str, np.ndarray]:
    """The final design (flat) and each iteration's objective of `OPTIMIZE[case]`'s run."""
    result = assay.optimize(load_problem(case), key=jax.random.key(SEED), **OPTIMIZE[case])
    design, _ = jax.flatten_util.ravel_pytree(result.design)
    return {
        "design": np.asarray(design),
        "objectives": np.array([record.objective for record in result.history]),
    }


def fit_gev(name: str) -> dict[str, Any]:
    """What `assay fit-gev tests/data/NAME.csv --json` prints, read back, less the volatile
    fields. The command runs in this process, after JAX has started, so that the `XLA_FLAGS`
    it sets for a JAX it expects to start do not choose the devices."""
    jax.devices()
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = assay_command(["fit-gev", str(DATA / f"{name}.csv"), *FIT_GEV[name], "--json"])
    if status != 0:
        raise RuntimeError(f"assay fit-gev on {name}.csv exited with status {status}")
    record = json.loads(printed.getvalue())
    return {field: value for field, value in record.items() if field not in VOLATILE_FIT_FIELDS}


def _plain(value: Any) -> Any:
    """Arrays as nested lists of Python floats (written by `repr`, so they read back exactly)."""
    if isinstance(value, np.ndarray):
        if value.dtype != np.float64:
            raise TypeError(f"expected float64 arrays, got {value.dtype}")
        return value.tolist()
    if isinstance(value, Mapping):
        return {name: _plain(entry) for name, entry in value.items()}
    return value


def _source_commit() -> str:
    """The commit of the imported `assay`'s checkout; refuses one with uncommitted changes."""
    package = Path(assay.__file__).resolve().parent

    def git(*arguments: str) -> str:
        return subprocess.run(
            ["git", "-C", str(package), *arguments], capture_output=True, text=True, check=True
        ).stdout.strip()

    changed = git("status", "--porcelain", "--", ".")
    if changed:
        raise SystemExit(
            f"{package} has uncommitted changes:\n{changed}\nGenerate golden outputs from a "
            "clean checkout (PYTHONPATH=/path/to/checkout/src), so that they can be reproduced."
        )
    return git("rev-parse", "HEAD")


def _write(name: str, settings: Mapping[str, Any], items: Mapping[str, Any], meta: Any) -> None:
    document = {
        "generated_by": "tests/golden/regenerate.py (see its docstring before running it)",
        **meta,
        "items": {
            item: {"settings": _plain(settings[item]), "values": _plain(values)}
            for item, values in items.items()
        },
    }
    path = GOLDEN / name
    path.write_text(json.dumps(document, indent=1, allow_nan=False) + "\n")
    print(f"wrote {path}")


def main() -> None:
    """Computes every item and writes the three files."""
    print(f"assay imported from {assay.__file__}")
    meta = {"source_commit": _source_commit(), "environment": environment()}
    _write(
        "block_maxima.json",
        BLOCK_MAXIMA,
        {case: block_maxima(case) for case in BLOCK_MAXIMA},
        meta,
    )
    _write("optimize.json", OPTIMIZE, {case: optimization(case) for case in OPTIMIZE}, meta)
    options = {name: {"options": FIT_GEV[name]} for name in FIT_GEV}
    _write("fit_gev.json", options, {name: fit_gev(name) for name in FIT_GEV}, meta)


if __name__ == "__main__":
    main()
