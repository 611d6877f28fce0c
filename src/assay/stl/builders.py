"""The Python way to write STL formulas: a signal compared with a threshold, and the temporal
operators with their intervals.

    signal("clearance") > 0.2             a Predicate
    always[0, 3](phi), eventually(phi)    Always, Eventually (without an interval: to the end)
    until[0, 5](phi, psi)                 Until

The formulas they make (`assay.stl.formula`) combine with `&`, `|` and `~`.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

from assay.stl.formula import (
    UNBOUNDED,
    Always,
    Eventually,
    Formula,
    Interval,
    Predicate,
    Until,
    check_name,
)

__all__ = ["Signal", "always", "eventually", "signal", "until"]


@dataclass(frozen=True)
class Signal:
    """A named signal; compare it with a real number to get a `Predicate`. Made by `signal`."""

    name: str

    def __post_init__(self) -> None:
        check_name(self.name)

    def _compare(self, op: str, threshold: object) -> Predicate:
        if isinstance(threshold, bool) or not isinstance(threshold, numbers.Real):
            raise TypeError(
                f"signal({self.name!r}) {op} {threshold!r}: a predicate compares a signal with "
                f"a real number (a Python int or float), got {type(threshold).__name__}"
            )
        return Predicate(self.name, op, float(threshold))

    def __gt__(self, threshold: float) -> Predicate:
        return self._compare(">", threshold)

    def __ge__(self, threshold: float) -> Predicate:
        return self._compare(">=", threshold)

    def __lt__(self, threshold: float) -> Predicate:
        return self._compare("<", threshold)

    def __le__(self, threshold: float) -> Predicate:
        return self._compare("<=", threshold)


def signal(name: str) -> Signal:
    """The signal `name`, to compare with a threshold: `signal("clearance") > 0.2`.

    Args:
        name: an identifier ([A-Za-z_][A-Za-z0-9_]*) other than G, F and U.

    Returns:
        A `Signal`; comparing it with >, >=, < or <= and a real number gives a `Predicate`
        (`0.2 < signal("x")` is `signal("x") > 0.2`).

    Example:
        >>> from assay.stl import signal
        >>> signal("clearance") > 0.2
        Predicate(signal='clearance', op='>', threshold=0.2)
        >>> print(1.5 >= signal("speed"))
        speed <= 1.5
    """
    return Signal(name)


class _Window:
    """A temporal operator over a chosen interval: what `always[a, b]` returns."""

    def __init__(self, operator: _Temporal, interval: Interval) -> None:
        self._operator = operator
        self._interval = interval

    def __call__(self, *children: Formula) -> Formula:
        return self._operator._build(children, self._interval)

    def __repr__(self) -> str:
        return f"{self._operator._name}[{self._interval.start!r}, {self._interval.end!r}]"


class _Temporal:
    """The temporal operators `always`, `eventually` (one formula) and `until` (two formulas).

    Subscript with an interval for a bounded window, `always[0, 3](phi)` (`always[2, None]`
    runs from 2 to the trace's end); call directly for the unbounded operator, to the end of
    the trace: `always(phi)`, `until(phi, psi)`.

    Example:
        >>> from assay.stl import always, eventually, signal, until
        >>> x, y = signal("x") > 0, signal("y") > 0
        >>> print(always[0, 3](x) & eventually(y))
        G[0,3](x > 0) & F(y > 0)
        >>> print(until[0, 5](x, y))
        x > 0 U[0,5] y > 0
    """

    def __init__(self, name: str, arity: int, kind: type) -> None:
        self._name = name
        self._arity = arity
        self._kind = kind

    def __getitem__(self, bounds: object) -> _Window:
        if not isinstance(bounds, tuple) or len(bounds) != 2:
            raise ValueError(
                f"{self._name}[...] takes two bounds, {self._name}[start, end] (end None for "
                f"the rest of the trace), got {self._name}[{bounds!r}]"
            )
        return _Window(self, Interval(*bounds))

    def __call__(self, *children: Formula) -> Formula:
        return self._build(children, UNBOUNDED)

    def _build(self, children: tuple[Formula, ...], interval: Interval) -> Formula:
        if len(children) != self._arity:
            raise ValueError(
                f"{self._name} takes {self._arity} formula(s), got {len(children)}: {children!r}"
            )
        return self._kind(*children, interval)

    def __repr__(self) -> str:
        return self._name


always = _Temporal("always", 1, Always)
eventually = _Temporal("eventually", 1, Eventually)
until = _Temporal("until", 2, Until)
