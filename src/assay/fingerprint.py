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

This module assembles the parts and holds `design_hash`, the identity of one design's values.
The records of distributions, arrays and code are made in `assay._fingerprint_identity`; the
differences in words (`differing_parts`, `fingerprint_differences`, `x64_hint`) are in
`assay.fingerprint_differences` and re-exported here.
"""

from __future__ import annotations

import json
import weakref
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import jax
import numpy as np

from assay._fingerprint_identity import array_part, code_identity, distribution_part, dumps, sha
from assay.fingerprint_differences import differing_parts, fingerprint_differences, x64_hint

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

_CACHE: weakref.WeakKeyDictionary[DesignProblem, dict[str, Any]] = weakref.WeakKeyDictionary()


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
    return sha(np.ascontiguousarray(flat).tobytes())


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
        >>> import dataclasses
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
    return sha(dumps(parts).encode())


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
            name: distribution_part(problem.exogenous[name]) for name in sorted(problem.exogenous)
        },
        "frozen": {
            name: array_part(np.asarray(problem.frozen[name], dtype=np.float64))
            for name in sorted(problem.frozen)
        },
        "bounds": {"lower": array_part(lower)["sha256"], "upper": array_part(upper)["sha256"]},
        "metrics": sorted(problem.metric_functions),
        "code": {
            "simulate": code_identity(problem.simulate, 0, set()),
            "cost": code_identity(problem.cost, 0, set()),
            "metrics": {name: code_identity(metrics[name], 0, set()) for name in sorted(metrics)},
            "sampler": None
            if problem.sampler is None
            else code_identity(problem.sampler, 0, set()),
            "constraints": None
            if problem.constraints is None
            else code_identity(problem.constraints, 0, set()),
        },
    }


def _canonical(value: Any) -> Any:
    return json.loads(dumps(value))
