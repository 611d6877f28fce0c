"""No import circle anywhere in `src/assay`.

Every module is parsed with `ast` (nothing is imported), and each `import` statement of an assay
module becomes an edge of a graph: module-level and function-level imports alike, except those
under `if TYPE_CHECKING:` (they never run). `from assay.pkg import name` is an edge to the
submodule `assay.pkg.name` when there is one, else to the package `assay.pkg`; a relative import
is resolved the same way. The test fails naming each cycle, module by module.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

SOURCE = Path(__file__).resolve().parents[1] / "src"
PACKAGE = "assay"


def module_files(root: Path = SOURCE) -> dict[str, Path]:
    """Every module of the package under `root`, by dotted name (a package by its own name)."""
    files = {}
    for path in sorted((root / PACKAGE).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        files[".".join(parts)] = path
    return files


def _type_checking_only(test: ast.expr) -> bool:
    """`if TYPE_CHECKING:` or `if typing.TYPE_CHECKING:`."""
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _import_nodes(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    """Every import statement that can run: at any depth, but not under `if TYPE_CHECKING:`."""
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _type_checking_only(node.test):
            for child in node.orelse:  # the `else:` of `if TYPE_CHECKING:` does run
                visit(child)
            return
        if isinstance(node, ast.Import | ast.ImportFrom):
            found.append(node)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def imports_of(name: str, path: Path, modules: set[str]) -> set[str]:
    """The assay modules that module `name` (at `path`) imports."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_package = path.name == "__init__.py"
    targets: set[str] = set()
    for node in _import_nodes(tree):
        if isinstance(node, ast.Import):
            targets.update(alias.name for alias in node.names)
            continue
        if node.level:
            # Relative: `.` is this module's package (a package is its own).
            base = name.split(".") if is_package else name.split(".")[:-1]
            base = base[: len(base) - (node.level - 1)]
            source = ".".join([*base, node.module] if node.module else base)
        else:
            source = node.module or ""
        for alias in node.names:
            submodule = f"{source}.{alias.name}"
            targets.add(submodule if submodule in modules else source)
    return {
        target
        for target in targets
        if (target == PACKAGE or target.startswith(PACKAGE + ".")) and target != name
    }


def import_graph(root: Path = SOURCE) -> dict[str, set[str]]:
    """`{module: the assay modules it imports}` for every module under `root`."""
    files = module_files(root)
    modules = set(files)
    graph = {}
    for name, path in files.items():
        targets = imports_of(name, path, modules)
        unknown = sorted(targets - modules)
        assert not unknown, f"{name} imports {unknown}, which are not modules of {PACKAGE}"
        graph[name] = targets
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles: one per strongly connected component of more than one module (or a
    module importing itself), each as a path that returns to its first module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def connect(node: str) -> None:  # Tarjan's algorithm
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in sorted(graph[node]):
            if target not in index:
                connect(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.remove(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1 or node in graph[node]:
                components.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            connect(node)
    return [_path_through(graph, component) for component in sorted(components)]


def _path_through(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """A shortest cycle from the component's first module back to it, inside the component."""
    start, members = component[0], set(component)
    previous: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following = []
        for node in frontier:
            for target in sorted(graph[node] & members):
                if target == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(previous[path[-1]])
                    return [start, *reversed(path[:-1]), start]
                if target not in previous:
                    previous[target] = node
                    following.append(target)
        frontier = following
    raise AssertionError(f"no cycle through {start} in {component}")  # pragma: no cover


def test_assay_has_no_import_cycle():
    found = cycles(import_graph())
    assert not found, "import cycles in src/assay:\n" + "\n".join(" -> ".join(c) for c in found)


def _write(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / PACKAGE / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_a_circle_through_a_function_level_import_is_found(tmp_path):
    root = _write(
        tmp_path,
        {
            "__init__.py": "",
            "a.py": "from assay.b import thing\n",
            "b.py": "def thing():\n    from assay import a\n    return a\n",
            "c.py": (
                "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from assay.a import x\n"
            ),
        },
    )
    graph = import_graph(root)
    assert graph["assay.b"] == {"assay.a"}  # `from assay import a`: the submodule
    assert graph["assay.c"] == set()  # type-checking only
    assert cycles(graph) == [["assay.a", "assay.b", "assay.a"]]


def test_a_circle_through_a_package_init_is_found(tmp_path):
    root = _write(
        tmp_path,
        {
            "__init__.py": "",
            "pkg/__init__.py": "from .inner import value\n",
            "pkg/inner.py": "from . import helper\nvalue = 1\n",
            "pkg/helper.py": "import assay.other\n",
            "other.py": "from assay.pkg import value\n",
        },
    )
    graph = import_graph(root)
    assert graph["assay.pkg"] == {"assay.pkg.inner"}
    assert graph["assay.pkg.inner"] == {"assay.pkg.helper"}
    assert graph["assay.other"] == {"assay.pkg"}  # `value` is no module: the package
    assert cycles(graph) == [
        ["assay.other", "assay.pkg", "assay.pkg.inner", "assay.pkg.helper", "assay.other"]
    ]


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("from . import b\n", {"assay.sub.b"}),
        ("from .. import other\n", {"assay.other"}),
        ("from ..sub.b import x\n", {"assay.sub.b"}),
        ("import numpy, assay.other\n", {"assay.other"}),
    ],
)
def test_relative_imports_resolve_to_modules(tmp_path, source, expected):
    root = _write(
        tmp_path,
        {"__init__.py": "", "other.py": "", "sub/__init__.py": "", "sub/b.py": "x = 1\n"},
    )
    (root / PACKAGE / "sub" / "a.py").write_text(source)
    modules = set(module_files(root))
    assert imports_of("assay.sub.a", root / PACKAGE / "sub" / "a.py", modules) == expected


def test_import_assay_leaves_jax_backend_unstarted():
    # The command sets XLA_FLAGS (one host device per core, fusion flags) after importing
    # assay; JAX reads them when its backend starts, so no import may start it (BlackJAX's
    # import did, and the command silently ran on one device).
    code = (
        "import os, assay, assay.failure, assay.cli\n"
        "os.environ['XLA_FLAGS'] = '--xla_force_host_platform_device_count=3'\n"
        "import jax\n"
        "print(len(jax.devices()))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    completed = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert completed.stdout.strip() == "3"
