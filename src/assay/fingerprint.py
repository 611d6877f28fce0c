"""What a design file, a checkpoint, a store or a certificate belongs to: the problem's fingerprint.

A problem's fingerprint is a JSON-ready record `{"digest": ..., "parts": {...}}`. The parts say
what a problem is, apart from its initial design's values and its label (`name`):

- `design`: the design's structure, one `{"path", "shape", "dtype"}` per pytree leaf (the path
  as `jax.tree_util.keystr` writes it), and the entry names when the problem gives its own
  (`DesignProblem.design_names`; otherwise `entry_names` follow from the paths).
- `exogenous`: for each name, the distribution's class, batch and event shapes, the dtypes of
  its floating-point parameters and a sha256 over its parameters: every array and number it
  holds, field by field by name (NumPyro's own flattening order differs between processes),
  with the classes of the distributions, transforms and constraints nested in it.
- `frozen`: each frozen name's value, as the shape and sha256 of its float64 bytes.
- `bounds`: the sha256 of the flat float64 lower and upper bounds.
- `metrics`: the names of the certifiable metrics (`cost` included).
- `code`: the identity of `simulate`, `cost`, each metric, `sampler` and `constraints` (`None`
  where the problem has none). A function's identity is its qualified name
  (`module.qualname`; a module run as a script or loaded from a `file.py:factory` spec is
  named by its file's stem, so both name it alike), the name of its module's file, the sha256
  of its own source (`inspect.getsource`), the sha256 of its module's file, and a sha256 of
  each value it captures: its closure cells, default arguments and the arguments of a
  `functools.partial`. Captured numbers, strings, arrays, distributions, dataclasses (an
  `equinox.Module`, the AGV case's `Variant` flags) and containers of them count by value;
  a captured function counts by its own identity; other objects count by their type only.
  A wrapped function (`jax.jit`, `functools.wraps`) counts as the function it wraps.

The module's file is hashed whole, so the fingerprint changes whenever the file that defines
the simulator changes, even by a comment: helpers the simulator calls from the same file count,
code in other modules (assay's blocks, JAX) does not (the certificate's provenance records the
versions). A function defined where no source can be read (a plain Python prompt) counts by its
bytecode and constants instead, which depend on the Python version; in a notebook
`inspect.getsource` reads the cell, and the module has no file.

The `digest` is the sha256 of the parts' canonical JSON (sorted keys, no spaces).
`fingerprint_differences` says in words which parts of two fingerprints differ. Where each is
written and checked: `docs/integrity.md`.

`design_hash`, the identity of one design's values, lives here too.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import hashlib
import inspect
import json
import sys
import types
import weakref
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax
import numpy as np
import numpyro.distributions as dist

if TYPE_CHECKING:
    from assay._types import Design
    from assay.problem import DesignProblem

__all__ = [
    "CODE_PARTS",
    "design_hash",
    "differing_parts",
    "fingerprint_differences",
    "fingerprint_digest",
    "problem_fingerprint",
    "x64_hint",
]

FORMAT = 1
"""The version of the parts' layout, stored in the parts (`"version"`)."""

CODE_PARTS = ("code", "bounds")
"""Parts that change with the problem's code while its design keeps its meaning: a design
file that differs only in these may be read with `allow_code_change=True`."""

_USER_MODULE_PREFIX = "assay_user_problem_"
"""How `assay.cases.load_problem` names the module of a `file.py:factory` spec (its suffix
differs between processes, so the fingerprint names such a module by its file's stem)."""

_MAX_DEPTH = 8
"""How deep captured values are followed (functions capturing functions capturing ...)."""

_ROLES = {
    "simulate": "the simulator",
    "cost": "the cost",
    "sampler": "the sampler",
    "constraints": "the constraints",
}

_CACHE: weakref.WeakKeyDictionary[DesignProblem, dict[str, Any]] = weakref.WeakKeyDictionary()
_FILE_HASHES: dict[str, tuple[int, int, str]] = {}


def design_hash(problem: DesignProblem, design: Design) -> str:
    """The sha256 hex digest of a design's flat float64 bytes (its identity in provenance).

    Example:
        >>> import hashlib
        >>> design_hash(toy_problem, jnp.array([1.0])) == hashlib.sha256(
        ...     np.array([1.0]).tobytes()
        ... ).hexdigest()
        True
    """
    flat = np.asarray(problem.flatten(design), dtype=np.float64)
    return _sha(np.ascontiguousarray(flat).tobytes())


def problem_fingerprint(problem: DesignProblem) -> dict[str, Any]:
    """The problem's fingerprint: `{"digest": sha256 hex, "parts": {...}}` (see the module).

    Computed once per problem object (a problem is immutable). Two problems built by the same
    code with the same settings have the same fingerprint, in any process.

    Example:
        >>> record = problem_fingerprint(toy_problem)
        >>> sorted(record["parts"])
        ['bounds', 'code', 'design', 'exogenous', 'frozen', 'metrics', 'version']
        >>> record["digest"] == fingerprint_digest(record["parts"])
        True
        >>> scaled = dataclasses.replace(toy_problem, cost=lambda trace: 100.0 * trace)
        >>> problem_fingerprint(scaled)["digest"] == record["digest"]
        False
    """
    cached = _CACHE.get(problem)
    if cached is None:
        parts = _canonical(_parts(problem))
        cached = {"digest": fingerprint_digest(parts), "parts": parts}
        _CACHE[problem] = cached
    return json.loads(json.dumps(cached))


def fingerprint_digest(parts: Mapping[str, Any]) -> str:
    """The sha256 hex digest of the parts' canonical JSON (sorted keys, no spaces).

    Example:
        >>> fingerprint_digest({"a": 1}) == fingerprint_digest({"a": 1.0})
        False
    """
    return _sha(_dumps(parts).encode())


def differing_parts(expected: Mapping[str, Any], found: Mapping[str, Any]) -> list[str]:
    """The names of the parts in which two fingerprints (or their parts) differ, sorted.

    Example:
        >>> frozen = toy_problem.freeze(b=0.5)
        >>> differing_parts(problem_fingerprint(toy_problem), problem_fingerprint(frozen))
        ['frozen']
    """
    a, b = _parts_of(expected), _parts_of(found)
    return sorted(name for name in set(a) | set(b) if a.get(name) != b.get(name))


def fingerprint_differences(
    expected: Mapping[str, Any],
    found: Mapping[str, Any],
    expected_label: str = "the file",
    found_label: str = "this problem",
) -> list[str]:
    """In words, each way two fingerprints (or their parts) differ; empty when they agree.

    Args:
        expected: the fingerprint recorded (in a file, or the caller's).
        found: the fingerprint of the problem at hand.
        expected_label, found_label: how the messages name the two sides.

    Example:
        >>> frozen = toy_problem.freeze(b=0.5)
        >>> fingerprint_differences(problem_fingerprint(toy_problem), problem_fingerprint(frozen))
        ["frozen names: the file freezes [], this problem freezes ['b']"]
    """
    a, b = _parts_of(expected), _parts_of(found)
    lines: list[str] = []
    if a.get("version") != b.get("version"):
        lines.append(
            f"fingerprint format: {expected_label} has version {a.get('version')!r}, "
            f"{found_label} has {b.get('version')!r}"
        )
        return lines
    labels = (expected_label, found_label)
    lines += _design_differences(a.get("design"), b.get("design"), labels)
    lines += _exogenous_differences(a.get("exogenous"), b.get("exogenous"), labels)
    lines += _frozen_differences(a.get("frozen"), b.get("frozen"), labels)
    if a.get("bounds") != b.get("bounds"):
        sides = ("lower", "upper")
        which = [side for side in sides if _get(a, "bounds", side) != _get(b, "bounds", side)]
        lines.append(f"the design's {' and '.join(which)} bounds differ")
    if a.get("metrics") != b.get("metrics"):
        lines.append(
            f"metric names: {expected_label} has {a.get('metrics')}, "
            f"{found_label} has {b.get('metrics')}"
        )
    lines += _code_differences(a.get("code"), b.get("code"), labels)
    if not lines and a != b:
        lines.append("the fingerprints differ in a way this version of assay cannot name")
    return lines


def x64_hint(differences: list[str]) -> str:
    """Advice to add when the differences are in dtypes (JAX runs 32-bit here, or did there).

    Example:
        >>> x64_hint(["the design's dtypes: the file has float64, this problem has float32"])[:12]
        ' JAX builds '
        >>> x64_hint([])
        ''
    """
    if not any("dtypes" in line for line in differences):
        return ""
    return (
        " JAX builds arrays in float32 unless 64-bit is on: call "
        "jax.config.update('jax_enable_x64', True) before building the problem (the command "
        "line does), or build it as the file's writer did."
    )


# --- the parts ----------------------------------------------------------------------------------


def _parts(problem: DesignProblem) -> dict[str, Any]:
    leaves = [
        {
            "path": jax.tree_util.keystr(path),
            "shape": list(np.shape(leaf)),
            "dtype": str(np.asarray(leaf).dtype),
        }
        for path, leaf in jax.tree_util.tree_flatten_with_path(problem.design)[0]
    ]
    lower, upper = problem.flat_bounds()
    metrics = dict(problem.metrics or {})
    return {
        "version": FORMAT,
        "design": {
            "leaves": leaves,
            "names": None if problem.design_names is None else list(problem.design_names),
        },
        "exogenous": {
            name: _distribution_part(problem.exogenous[name]) for name in sorted(problem.exogenous)
        },
        "frozen": {
            name: _array_part(np.asarray(problem.frozen[name], dtype=np.float64))
            for name in sorted(problem.frozen)
        },
        "bounds": {"lower": _array_part(lower)["sha256"], "upper": _array_part(upper)["sha256"]},
        "metrics": sorted(problem.metric_functions),
        "code": {
            "simulate": _code_identity(problem.simulate, 0, set()),
            "cost": _code_identity(problem.cost, 0, set()),
            "metrics": {name: _code_identity(metrics[name], 0, set()) for name in sorted(metrics)},
            "sampler": None
            if problem.sampler is None
            else _code_identity(problem.sampler, 0, set()),
            "constraints": None
            if problem.constraints is None
            else _code_identity(problem.constraints, 0, set()),
        },
    }


def _distribution_part(distribution: dist.Distribution) -> dict[str, Any]:
    dtypes: set[str] = set()
    parameters = _parameters(distribution, dtypes, 0)
    return {
        "distribution": _qualified_name(type(distribution)),
        "batch_shape": list(distribution.batch_shape),
        "event_shape": list(distribution.event_shape),
        "dtypes": sorted(dtypes),
        "parameters": _sha(_dumps(parameters).encode()),
    }


def _parameters(value: Any, dtypes: set[str], depth: int) -> Any:
    """A distribution's parameters by name, nested distributions and transforms included.

    A distribution's fields are read by name, in sorted order: NumPyro flattens a distribution
    in the order of a set of field names, which differs between processes.
    """
    if depth > _MAX_DEPTH:
        return ["deep", _qualified_name(type(value))]
    if isinstance(value, dist.Distribution):
        gather = getattr(type(value), "gather_pytree_data_fields", None)
        names = sorted(gather()) if callable(gather) else sorted(vars(value))
        fields = {
            name: _parameters(getattr(value, name, None), dtypes, depth + 1) for name in names
        }
        shapes = [list(value.batch_shape), list(value.event_shape)]
        return [_qualified_name(type(value)), shapes, fields]
    if _is_array_like(value) and np.asarray(value).dtype != object:
        array = np.asarray(value)
        if np.issubdtype(array.dtype, np.floating):
            dtypes.add(str(array.dtype))
        return _array_part(array)
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, list | tuple):
        return [_parameters(item, dtypes, depth + 1) for item in value]
    # A transform or a constraint: a pytree that NumPyro flattens in a fixed order; a
    # distribution inside it is described by name, as above.
    try:
        leaves, treedef = jax.tree_util.tree_flatten(
            value, is_leaf=lambda x: x is not value and isinstance(x, dist.Distribution)
        )
    except Exception:
        return ["object", _qualified_name(type(value))]
    if len(leaves) == 1 and leaves[0] is value:  # not a pytree
        return _value(value, depth + 1, set())
    return [_node_types(treedef), [_parameters(leaf, dtypes, depth + 1) for leaf in leaves]]


def _node_types(treedef: Any) -> list[Any]:
    """The classes of a pytree's nodes, depth first (transforms, constraints, containers)."""
    data = treedef.node_data()
    if data is None:
        return []
    return [_qualified_name(data[0]), [_node_types(child) for child in treedef.children()]]


def _array_part(array: Any) -> dict[str, Any]:
    array = np.ascontiguousarray(array)
    digest = hashlib.sha256(f"{array.dtype.str}{array.shape}".encode())
    digest.update(array.tobytes())
    return {"shape": list(array.shape), "dtype": str(array.dtype), "sha256": digest.hexdigest()}


def _is_array_like(value: Any) -> bool:
    return isinstance(value, np.ndarray | np.generic | jax.Array | int | float | complex)


# --- the identity of code -----------------------------------------------------------------------


def _code_identity(function: Any, depth: int, seen: set[int]) -> dict[str, Any]:
    """`{"name", "file", "source", "module", "captured"}` of a function (see the module)."""
    function = _unwrap(function)
    if isinstance(function, functools.partial):
        inner = _code_identity(function.func, depth + 1, seen)
        captured = dict(inner["captured"])
        captured["partial args"] = _value_digest(function.args, depth, seen)
        captured["partial keywords"] = _value_digest(function.keywords, depth, seen)
        return {**inner, "name": f"functools.partial({inner['name']})", "captured": captured}
    if isinstance(function, types.MethodType):
        inner = _code_identity(function.__func__, depth + 1, seen)
        captured = {**inner["captured"], "self": _value_digest(function.__self__, depth, seen)}
        return {**inner, "captured": captured}
    if isinstance(function, types.FunctionType):
        return {
            "name": _qualified_name(function),
            **_file_identity(function),
            "source": _source_digest(function),
            "captured": _captured(function, depth, seen),
        }
    if isinstance(function, types.BuiltinFunctionType | types.BuiltinMethodType):
        return {
            "name": _qualified_name(function),
            "file": None,
            "module": None,
            "source": None,
            "captured": {},
        }
    # An object with a `__call__`: its class's code and the object's own value.
    kind = type(function)
    return {
        "name": _qualified_name(kind),
        **_file_identity(kind),
        "source": _source_digest(kind),
        "captured": {"self": _value_digest(function, depth, seen)},
    }


def _unwrap(function: Any) -> Any:
    try:
        return inspect.unwrap(function)
    except ValueError:  # a cycle of __wrapped__
        return function


def _qualified_name(thing: Any) -> str:
    module = getattr(thing, "__module__", None) or "?"
    qualname = getattr(thing, "__qualname__", None) or getattr(thing, "__name__", None)
    return f"{_module_label(module)}.{qualname or type(thing).__qualname__}"


def _module_label(module_name: str) -> str:
    if module_name == "__main__" or module_name.startswith(_USER_MODULE_PREFIX):
        file = getattr(sys.modules.get(module_name), "__file__", None)
        if file:
            return Path(file).stem
    return module_name


def _file_identity(thing: Any) -> dict[str, Any]:
    """The name and sha256 of the file of the module that defines `thing` (`None`: no file)."""
    file = getattr(sys.modules.get(getattr(thing, "__module__", "") or ""), "__file__", None)
    if not file or not Path(file).is_file():
        return {"file": None, "module": None}
    return {"file": Path(file).name, "module": _file_digest(Path(file))}


def _file_digest(path: Path) -> str:
    stat = path.stat()
    key = str(path.resolve())
    cached = _FILE_HASHES.get(key)
    if cached is not None and cached[:2] == (stat.st_mtime_ns, stat.st_size):
        return cached[2]
    digest = _sha(path.read_bytes())
    _FILE_HASHES[key] = (stat.st_mtime_ns, stat.st_size, digest)
    return digest


def _source_digest(thing: Any) -> str | None:
    try:
        return _sha(inspect.getsource(thing).encode())
    except Exception:  # no source (a prompt), or source inspect cannot parse
        code = getattr(thing, "__code__", None)
        return None if code is None else "bytecode:" + _sha(_dumps(_code_value(code)).encode())


def _code_value(code: types.CodeType) -> list[Any]:
    """A code object by its bytecode, constants and names (nested code objects included)."""
    constants = [
        _code_value(c) if isinstance(c, types.CodeType) else _value(c, 0, set())
        for c in code.co_consts
    ]
    return [code.co_code.hex(), constants, list(code.co_names), list(code.co_varnames)]


def _captured(function: types.FunctionType, depth: int, seen: set[int]) -> dict[str, str]:
    """A digest of each value the function captures: closure cells and default arguments."""
    code = function.__code__
    values: dict[str, Any] = {}
    for name, cell in zip(code.co_freevars, function.__closure__ or (), strict=True):
        try:
            values[name] = cell.cell_contents
        except ValueError:  # a cell not yet filled
            values[name] = _Empty()
    defaults = function.__defaults__ or ()
    positional = code.co_varnames[: code.co_argcount]
    values.update(zip(positional[len(positional) - len(defaults) :], defaults, strict=True))
    values.update(function.__kwdefaults__ or {})
    return {name: _value_digest(values[name], depth, seen) for name in sorted(values)}


class _Empty:
    """An empty closure cell."""


def _value_digest(value: Any, depth: int, seen: set[int]) -> str:
    return _sha(_dumps(_value(value, depth + 1, seen)).encode())


def _value(value: Any, depth: int, seen: set[int]) -> Any:
    """A JSON-ready, process-independent description of a captured value (see the module)."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, enum.Enum):
        return ["enum", _qualified_name(type(value)), value.name]
    if isinstance(value, int):
        return ["int", str(value)]
    if isinstance(value, float | complex):
        return [type(value).__name__, repr(value)]
    if isinstance(value, bytes):
        return ["bytes", _sha(value)]
    if isinstance(value, np.ndarray | np.generic | jax.Array):
        try:
            return ["array", _array_value(value)]
        except Exception:  # an array that cannot be read (a tracer, a deleted buffer)
            return ["object", _qualified_name(type(value))]
    if isinstance(value, _Empty):
        return ["empty cell"]
    if isinstance(value, type):
        return ["type", _qualified_name(value)]
    if isinstance(value, types.ModuleType):
        return ["module", _module_label(value.__name__)]
    if depth > _MAX_DEPTH:
        return ["deep", _qualified_name(type(value))]
    if id(value) in seen:
        return ["cycle", _qualified_name(type(value))]
    seen.add(id(value))
    try:
        return _composite_value(value, depth, seen)
    except Exception:  # an object whose fields cannot be read counts by its type
        return ["object", _qualified_name(type(value))]
    finally:
        seen.discard(id(value))


def _composite_value(value: Any, depth: int, seen: set[int]) -> Any:
    if isinstance(value, dist.Distribution):
        return ["distribution", _distribution_part(value)]
    if _is_function(value):
        return ["function", _code_identity(value, depth + 1, seen)]
    if dataclasses.is_dataclass(value):
        fields = {
            field.name: _value(getattr(value, field.name, None), depth + 1, seen)
            for field in dataclasses.fields(value)
        }
        return ["dataclass", _qualified_name(type(value)), fields]
    if isinstance(value, list | tuple):
        items = [_value(item, depth + 1, seen) for item in value]
        return [_qualified_name(type(value)), items]
    if isinstance(value, Mapping):
        pairs = [[_value(k, depth + 1, seen), _value(v, depth + 1, seen)] for k, v in value.items()]
        return ["mapping", sorted(pairs, key=_dumps)]
    if isinstance(value, set | frozenset):
        return ["set", sorted((_value(item, depth + 1, seen) for item in value), key=_dumps)]
    if callable(value):
        return ["callable", _code_identity(value, depth + 1, seen)]
    return ["object", _qualified_name(type(value))]


def _is_function(value: Any) -> bool:
    if isinstance(
        value,
        types.FunctionType | types.MethodType | types.BuiltinFunctionType | functools.partial,
    ):
        return True
    return callable(value) and hasattr(value, "__wrapped__")


def _array_value(value: Any) -> dict[str, Any]:
    if isinstance(value, jax.Array) and jax.dtypes.issubdtype(value.dtype, jax.dtypes.prng_key):
        return {"key": _array_part(np.asarray(jax.random.key_data(value)))}
    array = np.asarray(value)
    if array.dtype == object:
        return {"objects": _qualified_name(type(value)), "shape": list(array.shape)}
    return _array_part(array)


# --- differences in words -----------------------------------------------------------------------


def _parts_of(record: Mapping[str, Any]) -> Mapping[str, Any]:
    parts = record.get("parts") if "parts" in record and "digest" in record else record
    return parts if isinstance(parts, Mapping) else {}


def _get(parts: Mapping[str, Any], *keys: str) -> Any:
    value: Any = parts
    for key in keys:
        value = value.get(key) if isinstance(value, Mapping) else None
    return value


def _leaf_text(leaf: Mapping[str, Any]) -> str:
    return f"{leaf.get('path') or 'the design'} {tuple(leaf.get('shape', ()))} {leaf.get('dtype')}"


def _listing(items: list[str], limit: int = 8) -> str:
    shown = ", ".join(items[:limit])
    return f"[{shown}{', ...' if len(items) > limit else ''}]"


def _design_differences(a: Any, b: Any, labels: tuple[str, str]) -> list[str]:
    if a == b:
        return []
    one, two = labels
    lines = []
    leaves_a, leaves_b = _get(a or {}, "leaves") or [], _get(b or {}, "leaves") or []
    if leaves_a != leaves_b:
        strip = [{k: v for k, v in leaf.items() if k != "dtype"} for leaf in leaves_a]
        if strip == [{k: v for k, v in leaf.items() if k != "dtype"} for leaf in leaves_b]:
            dtypes_a = sorted({leaf.get("dtype") for leaf in leaves_a})
            dtypes_b = sorted({leaf.get("dtype") for leaf in leaves_b})
            lines.append(
                f"the design's dtypes: {one} has {', '.join(map(str, dtypes_a))}, {two} has "
                f"{', '.join(map(str, dtypes_b))}"
            )
        else:
            lines.append(
                f"the design's structure: {one} has {_listing([_leaf_text(x) for x in leaves_a])}, "
                f"{two} has {_listing([_leaf_text(x) for x in leaves_b])}"
            )
    names_a, names_b = _get(a or {}, "names"), _get(b or {}, "names")
    if names_a != names_b:
        lines.append(
            f"the design's entry names: {one} has {names_a or 'names by path'}, "
            f"{two} has {names_b or 'names by path'}"
        )
    return lines


def _exogenous_differences(a: Any, b: Any, labels: tuple[str, str]) -> list[str]:
    if a == b:
        return []
    one, two = labels
    a, b = a or {}, b or {}
    lines = []
    if sorted(a) != sorted(b):
        lines.append(f"exogenous names: {one} has {sorted(a)}, {two} has {sorted(b)}")
    for name in sorted(set(a) & set(b)):
        x, y = a[name], b[name]
        if x == y:
            continue
        if x.get("distribution") != y.get("distribution"):
            lines.append(
                f"the distribution of {name!r}: {one} has {x.get('distribution')}, "
                f"{two} has {y.get('distribution')}"
            )
        elif (x.get("batch_shape"), x.get("event_shape")) != (
            y.get("batch_shape"),
            y.get("event_shape"),
        ):
            lines.append(
                f"the shape of {name!r} (batch, event): {one} has "
                f"{x.get('batch_shape')}, {x.get('event_shape')}; {two} has "
                f"{y.get('batch_shape')}, {y.get('event_shape')}"
            )
        elif x.get("dtypes") != y.get("dtypes"):
            lines.append(
                f"the dtypes of {name!r}'s parameters: {one} has {x.get('dtypes')}, "
                f"{two} has {y.get('dtypes')}"
            )
        else:
            lines.append(f"the parameters of {name!r}'s {x.get('distribution')} differ")
    return lines


def _frozen_differences(a: Any, b: Any, labels: tuple[str, str]) -> list[str]:
    if a == b:
        return []
    one, two = labels
    a, b = a or {}, b or {}
    if sorted(a) != sorted(b):
        return [f"frozen names: {one} freezes {sorted(a)}, {two} freezes {sorted(b)}"]
    names = [name for name in sorted(a) if a[name] != b[name]]
    return [f"the frozen value of {', '.join(repr(n) for n in names)} differs"]


def _code_differences(a: Any, b: Any, labels: tuple[str, str]) -> list[str]:
    if a == b:
        return []
    one, two = labels
    a, b = a or {}, b or {}
    roles: list[tuple[str, Any, Any]] = [
        (_ROLES[k], a.get(k), b.get(k)) for k in ("simulate", "cost")
    ]
    metrics_a, metrics_b = a.get("metrics") or {}, b.get("metrics") or {}
    roles += [
        (f"metric {name!r}", metrics_a[name], metrics_b[name])
        for name in sorted(set(metrics_a) & set(metrics_b))
    ]
    roles += [(_ROLES[k], a.get(k), b.get(k)) for k in ("sampler", "constraints")]
    lines = []
    only_module: list[str] = []
    for role, x, y in roles:
        if x == y:
            continue
        if x is None or y is None:
            has, lacks = (one, two) if y is None else (two, one)
            lines.append(f"{has} has {role} ({(x or y).get('name')}), {lacks} has none")
            continue
        if x.get("name") != y.get("name"):
            lines.append(f"{role}: {one} has {x.get('name')}, {two} has {y.get('name')}")
            continue
        aspects = []
        if x.get("source") != y.get("source"):
            aspects.append("its source")
        captured_a, captured_b = x.get("captured") or {}, y.get("captured") or {}
        changed = sorted(
            k for k in set(captured_a) | set(captured_b) if captured_a.get(k) != captured_b.get(k)
        )
        if changed:
            aspects.append(
                f"the value{'s' if len(changed) > 1 else ''} it captures ({', '.join(changed)})"
            )
        if (x.get("file"), x.get("module")) != (y.get("file"), y.get("module")):
            if not aspects:
                only_module.append(f"{role} ({x.get('name')})")
                continue
            aspects.append(f"its module's file ({y.get('file') or x.get('file')})")
        lines.append(f"{role}'s code ({x.get('name')}) differs: {', '.join(aspects)}")
    if only_module:
        lines.append(
            f"the file that defines {_and(only_module)} changed (its other code, or a comment)"
        )
    return lines


def _and(items: list[str]) -> str:
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} and {items[-1]}"


# --- helpers ------------------------------------------------------------------------------------


def _canonical(value: Any) -> Any:
    return json.loads(_dumps(value))


def _dumps(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()
