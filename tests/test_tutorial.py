"""docs/tutorial.md runs as printed: its python blocks, in order, in one namespace.

A block that starts with `# from docs/examples/quadrotor.py` is an excerpt of that file; it is
not run, but it must appear in the file word for word, so the tutorial cannot drift from it.
"""

import re
import textwrap
from pathlib import Path

import matplotlib
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TUTORIAL = ROOT / "docs" / "tutorial.md"
EXAMPLE = ROOT / "docs" / "examples" / "quadrotor.py"
EXCERPT = "# from docs/examples/quadrotor.py\n"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", TUTORIAL.read_text(), re.S)


def test_excerpts_are_copied_from_the_example_file():
    source = EXAMPLE.read_text()
    excerpts = [block for block in python_blocks() if block.startswith(EXCERPT)]
    assert len(excerpts) >= 2
    for block in excerpts:
        assert block[len(EXCERPT) :] in source, textwrap.shorten(block, 200)


def test_tutorial_runs_in_order(monkeypatch, capsys):
    matplotlib.use("Agg")
    monkeypatch.chdir(ROOT)  # the tutorial's paths are relative to the repository's root
    namespace: dict = {"__name__": "tutorial"}
    blocks = [block for block in python_blocks() if not block.startswith(EXCERPT)]
    assert len(blocks) >= 5
    for index, block in enumerate(blocks):
        exec(compile(block, f"{TUTORIAL.name} block {index}", "exec"), namespace)

    result, worst, slope = namespace["result"], namespace["worst"], namespace["slope"]
    problem = namespace["problem"]
    # what the tutorial's prose says about the results
    assert result.status == "converged"
    assert result.mean < 0.1 * result.initial_mean
    lower, upper = problem.flat_bounds()
    flat = np.asarray(problem.flatten(result.design))
    position_kp = 2  # flat order: attitude (kp, kd), position (kp, kd), sensor rate
    assert flat[position_kp] == upper[position_kp]
    assert np.all(flat > lower)
    assert np.sum(flat == upper) == 1
    assert worst.metric == "drift" and worst.kind == "worst-case"
    assert worst.statement.startswith("With 97% confidence")
    # a bound on 97% of blocks sits above the typical block and above most held-out blocks
    assert worst.bound > np.median(worst.maxima)
    assert np.mean(worst.holdout_maxima <= worst.bound) >= 0.8
    assert worst.soundness is not None and worst.soundness.sound
    assert slope.kind == "sensitivity" and slope.vary == ("wind_mean",)
    assert slope.bound is not None and 0 < slope.bound < np.inf
    assert (namespace["folder"] / "drift-cdf.png").stat().st_size > 1000
    printed = capsys.readouterr().out
    assert "planar quadrotor 5 design parameters" in printed
