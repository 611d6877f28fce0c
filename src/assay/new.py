"""Starter problem files: `assay new NAME` writes a commented, runnable problem to edit.

The starter is `assay/templates/problem.py`, a real module (a two-link arm reaching a target it
does not know exactly), so it is linted, type-checked and tested like the rest of assay.
"""

from __future__ import annotations

import importlib.resources
import json
import os
from pathlib import Path

__all__ = ["problem_template", "write_problem_template"]

_NAME_LINE = 'PROBLEM_NAME = "two_link_arm"\n'


def problem_template(name: str = "two_link_arm") -> str:
    """The starter problem's source text, with `name` as the problem's report label.

    Example:
        >>> text = problem_template("my_arm")
        >>> 'PROBLEM_NAME = "my_arm"' in text and "def make()" in text
        True
    """
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"name must be a non-empty string, got {name!r}")
    text = importlib.resources.files("assay.templates").joinpath("problem.py").read_text("utf-8")
    if text.count(_NAME_LINE) != 1:  # pragma: no cover - guards the template against edits
        raise RuntimeError("assay/templates/problem.py lost its PROBLEM_NAME line")
    return text.replace(_NAME_LINE, f"PROBLEM_NAME = {json.dumps(name)}\n")


def write_problem_template(path: str | os.PathLike[str], name: str | None = None) -> Path:
    """Write the starter problem to a new `.py` file, ready for `assay run path.py:make`.

    Args:
        path: the file to create; it must end in `.py` and must not exist yet.
        name: the problem's label in reports; default the file's stem.

    Returns:
        The path written.

    Raises:
        ValueError: if `path` exists, does not end in `.py`, or its folder does not exist.

    Example:
        >>> import tempfile
        >>> folder = Path(tempfile.mkdtemp())
        >>> written = write_problem_template(folder / "reach.py")
        >>> written.name, "def make()" in written.read_text()
        ('reach.py', True)
    """
    path = Path(path)
    if path.suffix != ".py":
        raise ValueError(
            f"a problem file must end in .py (assay loads it as path.py:make), got {str(path)!r}; "
            f"try {str(path.with_suffix('.py'))!r}"
        )
    if path.exists():
        raise ValueError(f"{str(path)!r} already exists; choose another name or remove it first")
    if not path.parent.is_dir():
        raise ValueError(f"folder {str(path.parent)!r} does not exist; create it first")
    text = problem_template(path.stem if name is None else name)
    # "x" mode: fail rather than overwrite if another process created the file meanwhile.
    try:
        with path.open("x", encoding="utf-8") as file:
            file.write(text)
    except FileExistsError:
        raise ValueError(f"{str(path)!r} already exists; choose another name") from None
    return path
