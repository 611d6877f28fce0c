"""The code in the README runs as printed, and prints what the README says it prints."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NUMBER = re.compile(r"-?\d[\d,]*\.?\d*(?:e[-+]?\d+)?")


def python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), re.S)


def printed_block(path: Path, index: int) -> str:
    """The plain block that follows the index-th Python block: what it prints."""
    text = path.read_text()
    after = text.split("```python\n")[index + 1].split("```", 1)[1]
    found = re.search(r"^```\n(.*?)^```", after, re.S | re.M)
    assert found, f"README.md: no output block after Python block {index}"
    return found.group(1)


def _numbers(text: str) -> list[float]:
    return [float(n.replace(",", "")) for n in NUMBER.findall(text)]


@pytest.mark.parametrize("index", range(len(python_blocks(ROOT / "README.md"))))
def test_readme_example_runs(index, capsys):
    namespace: dict = {"__name__": "readme"}
    exec(compile(python_blocks(ROOT / "README.md")[index], "README.md", "exec"), namespace)
    result = namespace["result"]
    assert result.mean < result.initial_mean
    assert result.status == "converged"
    printed, expected = capsys.readouterr().out, printed_block(ROOT / "README.md", index)
    # The words must match exactly; the numbers to 1e-6 relative (the last digits of a
    # full-precision float may differ between CPUs that vectorize differently).
    assert NUMBER.sub("#", printed) == NUMBER.sub("#", expected)
    assert _numbers(printed) == pytest.approx(_numbers(expected), rel=1e-6)
