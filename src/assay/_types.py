"""Shared type aliases for public signatures."""

from collections.abc import Callable, Mapping
from typing import Any, TypeAlias

from jaxtyping import Array, Float, PRNGKeyArray

PyTree: TypeAlias = Any
"""Any JAX pytree (nested dicts, tuples, lists, dataclasses) of arrays."""

Design: TypeAlias = PyTree
"""A design θ: a pytree of float arrays."""

Exogenous: TypeAlias = dict[str, Array]
"""One draw φ of the exogenous parameters: a dict from names to arrays."""

Trace: TypeAlias = PyTree
"""What a simulator returns."""

Key: TypeAlias = PRNGKeyArray
Scalar: TypeAlias = Float[Array, ""]
Vector: TypeAlias = Float[Array, " n"]

Simulator: TypeAlias = Callable[[Design, Exogenous], Trace]
Cost: TypeAlias = Callable[[Trace], Scalar]
Constraints: TypeAlias = Callable[[Design], Vector]
Metrics: TypeAlias = Mapping[str, Cost]
