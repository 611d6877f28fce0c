"""Golden outputs: numbers that must stay identical to the bit through a refactor (issue #14).

Each item is recomputed with the working tree's public API by the functions of
`tests/golden/regenerate.py` and compared exactly with what that script recorded from a clean
checkout: float64 arrays with `np.array_equal`, the JSON of `assay fit-gev --json` value for
value (a float equal to the bit, an int an int). A failure names the item and its first
differing entry.

- block maxima and top values of a small certificate of `toy`, `agv` and `manipulation`;
- the final design and each iteration's objective of a few L-BFGS-B iterations on `toy` and
  `agv`;
- `assay fit-gev --json` on `tests/data/{fremantle,glass,portpirie,venice}.csv`. Volatile
  fields left out of the comparison (`VOLATILE_FIT_FIELDS`): none, every field the command
  prints (mu, sigma, xi, their standard errors, nll, bound) is a number of the fit.

The numbers hold for the platform and device count they were made on (recorded in each file):
elsewhere the tests are skipped. They are bitwise where the rest of the recorded environment
(processor, JAX, NumPy and SciPy versions) is this one too. On another processor or library
version XLA and SciPy may round the same program differently, so the values are compared to a
relative `PORTABLE_TOLERANCE` instead: a refactor that changes the arithmetic moves results by
far more (an iteration, a sample), while rounding moved them by at most 1.1e-11 relative
between two x86-64 processors (the glass fit's mu, after L-BFGS-B's iterations). A change that
is meant to move them regenerates the files (see the script's docstring) and says why in its
commit message.
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

GOLDEN = Path(__file__).parent / "golden"

PORTABLE_TOLERANCE = 1e-8
"""Relative difference allowed where the golden file was made on another processor or with
other library versions (see the module's docstring)."""


def _generator() -> Any:
    spec = importlib.util.spec_from_file_location("golden_regenerate", GOLDEN / "regenerate.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


generator = _generator()


def _golden(file: str, item: str, settings: Any) -> tuple[dict[str, Any], str, float]:
    """The recorded values of `item`, checked to have been made with `settings` on this
    platform and device count (else the test is skipped), a note of the other ways this run's
    environment differs from the recorded one (for a failure's message), and the relative
    tolerance of the comparison: 0 (bitwise) where nothing differs."""
    document = json.loads((GOLDEN / file).read_text())
    recorded, here = document["environment"], generator.environment()
    for name in ("platform", "devices"):
        if recorded[name] != here[name]:
            pytest.skip(
                f"{file} was made with {name} {recorded[name]!r}, this run has {here[name]!r}; "
                "golden outputs are bitwise only where they were made"
            )
    assert item in document["items"], f"{file} has no item {item!r}: regenerate it"
    entry = document["items"][item]
    assert entry["settings"] == json.loads(json.dumps(settings)), (
        f"{file}[{item}] was made with settings {entry['settings']}, the generator now has "
        f"{settings}: regenerate the file if the change is meant"
    )
    changed = [
        f"{name} {recorded.get(name)!r} -> {here[name]!r}"
        for name in here
        if recorded.get(name) != here[name]
    ]
    if not changed:
        return entry["values"], "", 0.0
    note = (
        f" (environment changed since the golden was made: {', '.join(changed)}; compared "
        f"to a relative {PORTABLE_TOLERANCE:g})"
    )
    return entry["values"], note, PORTABLE_TOLERANCE


def _check_array(where: str, expected: list[Any], actual: np.ndarray, tolerance: float) -> None:
    golden = np.array(expected, dtype=np.float64)
    assert actual.dtype == np.float64, f"{where}: dtype {actual.dtype}, expected float64"
    assert actual.shape == golden.shape, f"{where}: shape {actual.shape}, expected {golden.shape}"
    differs = ~np.isclose(actual, golden, rtol=tolerance, atol=0.0, equal_nan=True)
    if not differs.any():
        return
    first = tuple(int(i) for i in np.argwhere(differs)[0])
    raise AssertionError(
        f"{where}: {int(differs.sum())} of {golden.size} entries differ; the first, at index "
        f"{first}, is {float(actual[first])!r}, golden {float(golden[first])!r}"
    )


def _same_value(expected: Any, actual: Any, tolerance: float) -> bool:
    """JSON numbers of one type, equal to a relative `tolerance` (NaN equal to NaN)."""
    if isinstance(expected, float) and isinstance(actual, float):
        if math.isnan(expected):
            return math.isnan(actual)
        return math.isclose(actual, expected, rel_tol=tolerance, abs_tol=0.0)
    return type(expected) is type(actual) and expected == actual


@pytest.mark.parametrize("case", sorted(generator.BLOCK_MAXIMA))
def test_block_maxima_of_a_small_certificate(case):
    golden, note, tolerance = _golden("block_maxima.json", case, generator.BLOCK_MAXIMA[case])
    values = generator.block_maxima(case)
    assert values.keys() == golden.keys()
    for name, array in values.items():
        _check_array(f"block maxima of {case}, {name}{note}", golden[name], array, tolerance)


@pytest.mark.parametrize("case", sorted(generator.OPTIMIZE))
def test_short_optimization(case):
    golden, note, tolerance = _golden("optimize.json", case, generator.OPTIMIZE[case])
    values = generator.optimization(case)
    assert values.keys() == golden.keys()
    for name, array in values.items():
        _check_array(f"optimization of {case}, {name}{note}", golden[name], array, tolerance)


@pytest.mark.parametrize("data", sorted(generator.FIT_GEV))
def test_fit_gev_json(data):
    golden, note, tolerance = _golden("fit_gev.json", data, {"options": generator.FIT_GEV[data]})
    output = generator.fit_gev(data)
    assert output.keys() == golden.keys(), (
        f"fit-gev on {data}.csv prints the fields {sorted(output)}, golden {sorted(golden)}"
    )
    for field in golden:
        assert _same_value(golden[field], output[field], tolerance), (
            f"fit-gev on {data}.csv{note}: {field} is {output[field]!r}, golden {golden[field]!r}"
        )
