"""Which method `assay.optimize` runs: a method value, or a name with shorthand options.

The one place that maps the names the command line takes (`--method L-BFGS-B`) and the
shorthand keywords of `optimize` (`tolerance`, `learning_rate`, `resample`, `scale`) onto a
method value.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

from assay.optimize.adam import Adam
from assay.optimize.cmaes import CMAES
from assay.optimize.lbfgsb import LBFGSB
from assay.optimize.method import Method
from assay.optimize.slsqp import SLSQP
from assay.optimize.trust_constr import TrustConstr

KINDS: tuple[type[Method], ...] = (LBFGSB, SLSQP, TrustConstr, Adam, CMAES)
"""Every built-in method, in the order the command line lists them."""

METHODS: tuple[str, ...] = tuple(kind.name for kind in KINDS)
"""The method names: `("L-BFGS-B", "SLSQP", "trust-constr", "adam", "cma-es+L-BFGS-B")`."""

CONSTRAINED_METHODS: tuple[str, ...] = tuple(kind.name for kind in KINDS if kind.constrained)
"""The names of the methods that honour `problem.constraints`."""


class Unset(enum.Enum):
    """The default of `optimize`'s shorthand options: not given, so the method's own applies."""

    UNSET = "unset"

    def __repr__(self) -> str:
        return "<the method's default>"


UNSET = Unset.UNSET


def choose_method(method: str | Method, **options: Any) -> Method:
    """The method value to run: `method` itself, or the method it names with `options`.

    Args:
        method: a method value (`LBFGSB(tolerance=1e-8)`), or a name from `METHODS` for
            that method with its defaults.
        **options: shorthand options by name (`UNSET`: not given), each one of the named
            method's fields: `choose_method("adam", learning_rate=0.05)` is
            `Adam(learning_rate=0.05)`.

    Raises:
        ValueError: an unknown name; an option the method does not take (the message says
            which method takes it); an option given beside a method value, which holds its
            own; or an option's value the method refuses.

    Example:
        >>> choose_method("adam", learning_rate=0.05, tolerance=UNSET)
        Adam(learning_rate=0.05, resample=False)
        >>> try:
        ...     choose_method("L-BFGS-B", learning_rate=0.05)
        ... except ValueError as error:
        ...     print(error)  # doctest: +ELLIPSIS
        learning_rate is an option of Adam, not of 'L-BFGS-B'; pass method=Adam(...
    """
    given = {name: value for name, value in options.items() if value is not UNSET}
    if isinstance(method, Method):
        for name, value in given.items():
            if name not in _fields(type(method)):
                _refuse(name, value, method.name)
            value_of_method: Any = method
            changed = dataclasses.replace(value_of_method, **{name: value})
            raise ValueError(
                f"{name}={value!r} was given beside method={method!r}, which holds its own "
                f"options; pass method={changed!r} instead"
            )
        return method
    if isinstance(method, type) and issubclass(method, Method):
        raise ValueError(
            f"method must be a method value, got the class {method.__name__}: "
            f"pass method={method.__name__}()"
        )
    if not isinstance(method, str):
        raise ValueError(
            f"method must be a method name (one of {list(METHODS)}) or a method value such as "
            f"assay.LBFGSB(), got {method!r}"
        )
    kinds = {kind.name: kind for kind in KINDS}
    if method not in kinds:
        raise ValueError(
            f"unknown method {method!r}; choose one of {list(METHODS)}, or pass a method value "
            "(assay.LBFGSB(...), assay.SLSQP(...), assay.TrustConstr(...), assay.Adam(...), "
            "assay.CMAES(...))"
        )
    kind = kinds[method]
    for name, value in given.items():
        if name not in _fields(kind):
            _refuse(name, value, method)
    return kind(**given)


def _fields(kind: type[Method]) -> tuple[str, ...]:
    """The options a method takes: its dataclass fields."""
    dataclass: Any = kind
    return tuple(field.name for field in dataclasses.fields(dataclass))


def _refuse(name: str, value: Any, method: str) -> None:
    """Raise for the option `name`, which the method named `method` does not take."""
    takers = [kind.__name__ for kind in KINDS if name in _fields(kind)]
    listed = takers[0] if len(takers) == 1 else f"{', '.join(takers[:-1])} and {takers[-1]}"
    raise ValueError(
        f"{name} is an option of {listed}, not of {method!r}; pass "
        f"method={takers[0]}({name}={value!r}) to run {takers[0]}, or leave {name} out"
    )
