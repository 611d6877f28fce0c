"""How a fingerprint describes what a problem holds, in JSON-ready records that are the same in
every process: a distribution (`distribution_part`), an array (`array_part`) and a function
(`code_identity`: its name, its source, its module's file and the values it captures). What each
record holds is described in `assay.fingerprint`, which assembles them into a problem's parts.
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
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np
import numpyro.distributions as dist

__all__ = ["array_part", "code_identity", "distribution_part", "dumps", "sha"]

_USER_MODULE_PREFIX = "assay_user_problem_"
"""How `assay.cases.load_problem` names the module of a `file.py:factory` spec (its suffix
differs between processes, so the fingerprint names such a module by its file's stem)."""

_MAX_DEPTH = 8
"""How deep captured values are followed (functions capturing functions capturing ...)."""

_FILE_HASHES: dict[str, tuple[int, int, str]] = {}


def distribution_part(distribution: dist.Distribution) -> dict[str, Any]:
    """A distribution's class, shapes, parameter dtypes and the sha256 of its parameters.

    Example:
        >>> part = distribution_part(dist.Normal(0.0, 1.0))
        >>> part["distribution"], part["batch_shape"], part["dtypes"]
        ('numpyro.distributions.continuous.Normal', [], ['float64'])
    """
    dtypes: set[str] = set()
    parameters = _parameters(distribution, dtypes, 0)
    return {
        "distribution": _qualified_name(type(distribution)),
        "batch_shape": list(distribution.batch_shape),
        "event_shape": list(distribution.event_shape),
        "dtypes": sorted(dtypes),
        "parameters": sha(dumps(parameters).encode()),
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
        return array_part(array)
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


def array_part(array: Any) -> dict[str, Any]:
    """An array's shape and dtype, and a sha256 over its dtype, shape and bytes.

    Example:
        >>> part = array_part(np.zeros((2, 3)))
        >>> part["shape"], part["dtype"], len(part["sha256"])
        ([2, 3], 'float64', 64)
    """
    array = np.ascontiguousarray(array)
    digest = hashlib.sha256(f"{array.dtype.str}{array.shape}".encode())
    digest.update(array.tobytes())
    return {"shape": list(array.shape), "dtype": str(array.dtype), "sha256": digest.hexdigest()}


def _is_array_like(value: Any) -> bool:
    return isinstance(value, np.ndarray | np.generic | jax.Array | int | float | complex)


# --- the identity of code -----------------------------------------------------------------------


def code_identity(function: Any, depth: int, seen: set[int]) -> dict[str, Any]:
    """`{"name", "file", "source", "module", "captured"}` of a function (see `assay.fingerprint`).

    `depth` is how deep in captured values the function was found (0 for a problem's own) and
    `seen` the ids of the values being described, which stops a cycle.

    Example:
        >>> identity = code_identity(dumps, 0, set())
        >>> identity["name"], identity["file"], identity["captured"]
        ('assay._fingerprint_identity.dumps', '_fingerprint_identity.py', {})
    """
    function = _unwrap(function)
    if isinstance(function, functools.partial):
        inner = code_identity(function.func, depth + 1, seen)
        captured = dict(inner["captured"])
        captured["partial args"] = _value_digest(function.args, depth, seen)
        captured["partial keywords"] = _value_digest(function.keywords, depth, seen)
        return {**inner, "name": f"functools.partial({inner['name']})", "captured": captured}
    if isinstance(function, types.MethodType):
        inner = code_identity(function.__func__, depth + 1, seen)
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
    digest = sha(path.read_bytes())
    _FILE_HASHES[key] = (stat.st_mtime_ns, stat.st_size, digest)
    return digest


def _source_digest(thing: Any) -> str | None:
    try:
        return sha(inspect.getsource(thing).encode())
    except Exception:  # no source (a prompt), or source inspect cannot parse
        code = getattr(thing, "__code__", None)
        return None if code is None else "bytecode:" + sha(dumps(_code_value(code)).encode())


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
    return sha(dumps(_value(value, depth + 1, seen)).encode())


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
        return ["bytes", sha(value)]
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
        return ["distribution", distribution_part(value)]
    if _is_function(value):
        return ["function", code_identity(value, depth + 1, seen)]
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
        return ["mapping", sorted(pairs, key=dumps)]
    if isinstance(value, set | frozenset):
        return ["set", sorted((_value(item, depth + 1, seen) for item in value), key=dumps)]
    if callable(value):
        return ["callable", code_identity(value, depth + 1, seen)]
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
        return {"key": array_part(np.asarray(jax.random.key_data(value)))}
    array = np.asarray(value)
    if array.dtype == object:
        return {"objects": _qualified_name(type(value)), "shape": list(array.shape)}
    return array_part(array)


def dumps(value: Any) -> str:
    """Canonical JSON: sorted keys, no spaces, no NaN.

    Example:
        >>> dumps({"b": [1, 2.5], "a": None})
        '{"a":null,"b":[1,2.5]}'
    """
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def sha(data: bytes) -> str:
    """The sha256 hex digest of `data`.

    Example:
        >>> sha(b"")[:16]
        'e3b0c44298fc1c14'
    """
    return hashlib.sha256(data).hexdigest()
