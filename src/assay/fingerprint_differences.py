"""In words, how two problem fingerprints (`assay.fingerprint`) differ: which parts
(`differing_parts`), what in each (`fingerprint_differences`), and what to do when the
difference is in dtypes (`x64_hint`). Design files, checkpoints, stores and workers quote these
lines when they refuse a problem that is not the one they were written for.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from assay._design_text import listing

__all__ = ["differing_parts", "fingerprint_differences", "x64_hint"]

_ROLES = {
    "simulate": "the simulator",
    "cost": "the cost",
    "sampler": "the sampler",
    "constraints": "the constraints",
}


def differing_parts(expected: Mapping[str, Any], found: Mapping[str, Any]) -> list[str]:
    """The names of the parts in which two fingerprints (or their parts) differ, sorted.

    Example:
        >>> ours = {"frozen": {}, "metrics": ["cost"], "version": 1}
        >>> differing_parts(ours, {**ours, "frozen": {"b": {"shape": []}}, "version": 2})
        ['frozen', 'version']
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
        >>> from assay.fingerprint import problem_fingerprint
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
    lines += _described(a, b, "design", _design_differences, labels)
    lines += _described(a, b, "exogenous", _exogenous_differences, labels)
    lines += _described(a, b, "frozen", _frozen_differences, labels)
    if a.get("bounds") != b.get("bounds"):
        sides = ("lower", "upper")
        which = [side for side in sides if _get(a, "bounds", side) != _get(b, "bounds", side)]
        lines.append(f"the design's {' and '.join(which)} bounds differ")
    if a.get("metrics") != b.get("metrics"):
        lines.append(
            f"metric names: {expected_label} has {a.get('metrics')}, "
            f"{found_label} has {b.get('metrics')}"
        )
    lines += _described(a, b, "code", _code_differences, labels)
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


# --- the parts, one by one ---------------------------------------------------------------------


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


def _described(
    a: Mapping[str, Any],
    b: Mapping[str, Any],
    part: str,
    describe: Callable[[Any, Any, tuple[str, str]], list[str]],
    labels: tuple[str, str],
) -> list[str]:
    """`describe`'s lines for a part in which the two sides differ (`{}` for a side without it)."""
    x, y = a.get(part), b.get(part)
    return [] if x == y else describe(x or {}, y or {}, labels)


def _design_differences(a: Any, b: Any, labels: tuple[str, str]) -> list[str]:
    one, two = labels
    lines = []
    leaves_a, leaves_b = _get(a, "leaves") or [], _get(b, "leaves") or []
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
                f"the design's structure: {one} has {listing([_leaf_text(x) for x in leaves_a])}, "
                f"{two} has {listing([_leaf_text(x) for x in leaves_b])}"
            )
    names_a, names_b = _get(a, "names"), _get(b, "names")
    if names_a != names_b:
        lines.append(
            f"the design's entry names: {one} has {names_a or 'names by path'}, "
            f"{two} has {names_b or 'names by path'}"
        )
    return lines


def _exogenous_differences(a: Any, b: Any, labels: tuple[str, str]) -> list[str]:
    one, two = labels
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
    one, two = labels
    if sorted(a) != sorted(b):
        return [f"frozen names: {one} freezes {sorted(a)}, {two} freezes {sorted(b)}"]
    names = [name for name in sorted(a) if a[name] != b[name]]
    return [f"the frozen value of {', '.join(repr(n) for n in names)} differs"]


def _code_differences(a: Any, b: Any, labels: tuple[str, str]) -> list[str]:
    one, two = labels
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
