"""`Record`: the JSON round trip that the certify package's result values share.

A result (a fit, a test, a diagnostic panel, a table) is a frozen dataclass of numbers, strings,
NumPy arrays, tuples, dicts, optional values and nested results. Deriving it from `Record` gives
it ``to_dict`` (a JSON-ready dict, one key per field in declaration order) and ``from_dict`` (its
inverse). Each value is converted by its field's declared type: an array (``np.ndarray``, or
jaxtyping's ``Float``, ``Int`` or ``Bool[np.ndarray, ...]``) becomes nested lists of floats,
ints or bools and is read back as a float64, int64 or bool array; a tuple becomes a list; a
nested `Record`, or any value with ``to_dict`` and ``from_dict`` (a `Certificate`), uses its
own methods; a scalar is written as it is and read through its type
(``float``, ``int``, ``bool``, ``str``). Fields missing from the dict take their defaults, and
keys that are not fields (values a class derives for readers of the JSON) are ignored.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple, Self

import jaxtyping
import numpy as np

__all__ = ["Record"]

_ARRAY_DTYPES = (np.float64, np.int64, np.bool_)
"""Array dtypes a field can declare, tried in this order against a jaxtyping annotation's."""


class _Codec(NamedTuple):
    """How one declared type is written to JSON and read back."""

    write: Callable[[Any], Any]
    read: Callable[[Any], Any]


def _same(value: Any) -> Any:
    return value


def _array_dtype(hint: type) -> type:
    if issubclass(hint, np.ndarray):
        return np.float64
    for dtype in _ARRAY_DTYPES:
        if np.dtype(dtype).name in hint.dtypes:  # type: ignore[attr-defined]
            return dtype
    raise TypeError(f"no JSON form for arrays of {hint}: declare Float, Int or Bool")


def _codec(hint: Any) -> _Codec:
    """The codec of a declared type (``typing.get_type_hints``'s form)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return _Codec(_same, _same)
    if origin in (typing.Union, types.UnionType):
        (inner,) = (arg for arg in args if arg is not type(None))
        some = _codec(inner)
        return _Codec(
            lambda v: None if v is None else some.write(v),
            lambda v: None if v is None else some.read(v),
        )
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        each = _codec(args[0])
        return _Codec(lambda v: [each.write(x) for x in v], lambda v: tuple(map(each.read, v)))
    if origin is tuple:
        parts = [_codec(arg) for arg in args]
        return _Codec(
            lambda v: [c.write(x) for c, x in zip(parts, v, strict=True)],
            lambda v: tuple(c.read(x) for c, x in zip(parts, v, strict=True)),
        )
    if origin is dict:
        item = _codec(args[1])
        return _Codec(
            lambda v: {k: item.write(x) for k, x in v.items()},
            lambda v: {k: item.read(x) for k, x in v.items()},
        )
    if isinstance(hint, type) and all(hasattr(hint, m) for m in ("to_dict", "from_dict")):
        return _Codec(lambda v: v.to_dict(), typing.cast(Any, hint).from_dict)
    if isinstance(hint, type) and issubclass(hint, np.ndarray | jaxtyping.AbstractArray):
        dtype = _array_dtype(hint)
        return _Codec(
            lambda v: np.asarray(v, dtype=dtype).tolist(), lambda v: np.asarray(v, dtype=dtype)
        )
    if hint in (float, int, bool, str):
        return _Codec(_same, hint)
    raise TypeError(f"no JSON form for the declared type {hint!r}")


_FIELDS: dict[type, tuple[tuple[dataclasses.Field[Any], _Codec], ...]] = {}
"""`_fields`' answers by class: the declared types are read once per class."""


def _fields(cls: type) -> tuple[tuple[dataclasses.Field[Any], _Codec], ...]:
    """Each field of the dataclass `cls` with the codec of its declared type."""
    if cls not in _FIELDS:
        hints = typing.get_type_hints(cls)
        _FIELDS[cls] = tuple((f, _codec(hints[f.name])) for f in dataclasses.fields(cls))
    return _FIELDS[cls]


class Record:
    """Base of a frozen dataclass result: ``to_dict`` and ``from_dict`` by its declared types.

    Example:
        >>> @dataclasses.dataclass(frozen=True)
        ... class Interval(Record):
        ...     ends: tuple[float, float]
        ...     points: np.ndarray
        ...     note: str | None = None
        >>> d = Interval((0.0, 1.0), np.array([0.5])).to_dict()
        >>> d
        {'ends': [0.0, 1.0], 'points': [0.5], 'note': None}
        >>> Interval.from_dict(d).ends
        (0.0, 1.0)
    """

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``json.dumps`` works; inf and NaN use Python's JSON extensions)."""
        return {f.name: codec.write(getattr(self, f.name)) for f, codec in _fields(type(self))}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        """Inverse of `to_dict`."""
        values = {}
        for f, codec in _fields(cls):
            if f.name in d:
                values[f.name] = codec.read(d[f.name])
            elif f.default is not dataclasses.MISSING:
                values[f.name] = f.default
            elif f.default_factory is not dataclasses.MISSING:
                values[f.name] = f.default_factory()
            else:
                raise ValueError(
                    f"{cls.__name__}.from_dict needs the field {f.name!r}; the dict has "
                    f"{sorted(d)}: give a dict that {cls.__name__}.to_dict wrote"
                )
        return cls(**values)
