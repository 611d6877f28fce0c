"""The code in the README runs as printed."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), re.S)


@pytest.mark.parametrize("index", range(len(python_blocks(ROOT / "README.md"))))
def test_readme_example_runs(index, capsys):
    namespace: dict = {"__name__": "readme"}
    exec(compile(python_blocks(ROOT / "README.md")[index], "README.md", "exec"), namespace)
    result = namespace["result"]
    assert result.mean < result.initial_mean
    assert result.status == "converged"
