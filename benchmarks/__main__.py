"""Run every benchmark module and print (figure, value, unit) rows as a table.

JAX is configured as the `assay` command configures it (float64, one host device per core), so
the figures describe what a user of the command gets. `python -m benchmarks core agv` runs only
the named modules.
"""

import importlib
import pkgutil
import sys
import time
from pathlib import Path

from assay.cli import _configure_jax, table


def main(names: list[str]) -> int:
    _configure_jax()
    import jax

    available = sorted(
        module.name[len("bench_") :]
        for module in pkgutil.iter_modules([str(Path(__file__).parent)])
        if module.name.startswith("bench_")
    )
    chosen = names or available
    unknown = sorted(set(chosen) - set(available))
    if unknown:
        print(f"unknown benchmark(s) {unknown}; available: {available}", file=sys.stderr)
        return 2
    print(f"jax {jax.__version__}, {len(jax.devices())} host device(s), float64")
    rows = []
    for name in chosen:
        started = time.perf_counter()
        module = importlib.import_module(f"benchmarks.bench_{name}")
        for figure, value, unit in module.rows():
            rows.append((name, figure, value, unit))
        rows.append((name, "(benchmark module wall time)", time.perf_counter() - started, "s"))
    print(table(rows, ("module", "figure", "value", "unit")))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
