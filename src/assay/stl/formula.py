"""The formulas of signal temporal logic as small immutable values.

A formula is built from predicates on named signals (`signal("clearance") > 0.2`), the boolean
operators `&`, `|`, `~` and the temporal operators `always`, `eventually` and `until`, each
over an `Interval` of time. Formulas are frozen dataclasses: hashable, compared by value, and
printed (`str`) in the text syntax that `assay.stl.parse` reads back.
"""

from __future__ import annotations

import abc
import numbers
import re
from dataclasses import dataclass, field
from typing import ClassVar, NoReturn

from assay._text import real

__all__ = [
    "Always",
    "And",
    "Eventually",
    "Formula",
    "Interval",
    "Not",
    "Or",
    "Predicate",
    "Signal",
    "Until",
    "always",
    "eventually",
    "implies",
    "signal",
    "until",
]

NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
KEYWORDS = frozenset({"G", "F", "U"})
OPERATORS = (">", ">=", "<", "<=")

# Binding strength in the text syntax, loosest first; `->` (0) is not a node of its own.
_OR, _AND, _UNTIL, _UNARY, _ATOM = 1, 2, 3, 4, 5


def format_number(value: float) -> str:
    """The shortest text that reads back as `value` (integers without a trailing '.0')."""
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


@dataclass(frozen=True)
class Interval:
    """A time interval [start, end] in the trace's time units; `end=None` runs to the trace's end.

    Args:
        start: the first time, >= 0.
        end: the last time, >= start, or None for the rest of the trace (unbounded).

    Example:
        >>> from assay.stl import Interval
        >>> Interval(0, 3), str(Interval(0.5, None))
        (Interval(start=0.0, end=3.0), '[0.5,inf]')
    """

    start: float
    end: float | None = None

    def __post_init__(self) -> None:
        start = real(self.start, "an interval's start")
        if start < 0:
            raise ValueError(f"an interval's start must be >= 0, got {self.start!r}")
        end = None if self.end is None else real(self.end, "an interval's end")
        if end is not None and end < start:
            raise ValueError(
                f"an interval's end must be >= its start, got [{self.start!r}, {self.end!r}]"
            )
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "end", end)

    @property
    def bounded(self) -> bool:
        """Whether the interval has a finite end."""
        return self.end is not None

    def __str__(self) -> str:
        end = "inf" if self.end is None else format_number(self.end)
        return f"[{format_number(self.start)},{end}]"


UNBOUNDED = Interval(0.0, None)


class Formula(abc.ABC):
    """The base of every STL formula: combine formulas with `&` (and), `|` (or), `~` (not).

    Every formula has `signals` (the names it reads), `horizon` (how far ahead of t = 0 it
    looks, in time units; None when an unbounded operator is on the way) and `temporal`
    (whether it has a temporal operator).

    Example:
        >>> from assay.stl import signal, always
        >>> phi = always[0, 3](signal("clearance") > 0.2) & (signal("speed") < 2)
        >>> sorted(phi.signals), phi.horizon, phi.temporal
        (['clearance', 'speed'], 3.0, True)
        >>> print(~phi)
        !(G[0,3](clearance > 0.2) & speed < 2)
    """

    _level: ClassVar[int] = _ATOM

    @property
    def signals(self) -> frozenset[str]:
        """The names of the signals the formula reads."""
        return frozenset().union(*(child.signals for child in self.children_of()))

    @property
    @abc.abstractmethod
    def horizon(self) -> float | None:
        """How far ahead of t = 0 the formula looks (time units); None if unbounded."""

    @property
    def temporal(self) -> bool:
        """Whether the formula has a temporal operator."""
        return any(child.temporal for child in self.children_of())

    def children_of(self) -> tuple[Formula, ...]:
        """The formula's direct subformulas."""
        return ()

    def __and__(self, other: Formula) -> And:
        return And((self, _formula(other, "&")))

    def __rand__(self, other: Formula) -> And:
        return And((_formula(other, "&"), self))

    def __or__(self, other: Formula) -> Or:
        return Or((self, _formula(other, "|")))

    def __ror__(self, other: Formula) -> Or:
        return Or((_formula(other, "|"), self))

    def __invert__(self) -> Not:
        return Not(self)

    def __bool__(self) -> NoReturn:
        raise TypeError(
            f"a formula has no truth value of its own ({self}): combine formulas with "
            "&, | and ~ rather than and, or and not, and write 0 < x < 1 as "
            "(signal('x') > 0) & (signal('x') < 1)"
        )


def _formula(value: object, where: str) -> Formula:
    if not isinstance(value, Formula):
        raise ValueError(
            f"{where} combines formulas, got {value!r} ({type(value).__name__}); build one "
            "with signal(name) > threshold or assay.stl.parse"
        )
    return value


def _wrap(child: Formula, above: int) -> str:
    """`child`'s text, in parentheses unless it binds more tightly than level `above`."""
    return str(child) if child._level > above else f"({child})"


def _max_horizon(children: tuple[Formula, ...]) -> float | None:
    horizons = [child.horizon for child in children]
    return None if any(h is None for h in horizons) else max(h for h in horizons if h is not None)


def _later(interval: Interval, horizon: float | None) -> float | None:
    return None if interval.end is None or horizon is None else interval.end + horizon


@dataclass(frozen=True)
class Predicate(Formula):
    """`signal op threshold`: robustness x - c for > and >=, c - x for < and <=.

    Example:
        >>> from assay.stl import Predicate
        >>> print(Predicate("clearance", ">", 0.2))
        clearance > 0.2
    """

    signal: str
    op: str
    threshold: float

    def __post_init__(self) -> None:
        _check_name(self.signal)
        if self.op not in OPERATORS:
            raise ValueError(f"a predicate's op must be one of {OPERATORS}, got {self.op!r}")
        object.__setattr__(self, "threshold", real(self.threshold, "a predicate's threshold"))

    @property
    def signals(self) -> frozenset[str]:
        return frozenset({self.signal})

    @property
    def horizon(self) -> float:
        return 0.0

    def __str__(self) -> str:
        return f"{self.signal} {self.op} {format_number(self.threshold)}"


@dataclass(frozen=True)
class Not(Formula):
    """Negation: robustness -rho(child).

    Example:
        >>> from assay.stl import signal
        >>> print(~(signal("x") > 1))
        !(x > 1)
    """

    child: Formula
    _level: ClassVar[int] = _UNARY

    def __post_init__(self) -> None:
        _formula(self.child, "Not")

    def children_of(self) -> tuple[Formula, ...]:
        return (self.child,)

    @property
    def horizon(self) -> float | None:
        return self.child.horizon

    def __str__(self) -> str:
        return f"!({self.child})"


def _flatten(kind: type, children: tuple[Formula, ...], name: str) -> tuple[Formula, ...]:
    if not isinstance(children, tuple):
        raise ValueError(f"{name}'s children must be a tuple of formulas, got {children!r}")
    flat: list[Formula] = []
    for child in children:
        _formula(child, name)
        flat.extend(child.children if isinstance(child, kind) else (child,))  # type: ignore[attr-defined]
    if len(flat) < 2:
        raise ValueError(f"{name} needs at least two children, got {len(flat)}: {children!r}")
    return tuple(flat)


@dataclass(frozen=True)
class And(Formula):
    """Conjunction of two or more formulas: robustness min of the children's. Nested Ands
    flatten into one (`a & b & c` is one And of three children).

    Example:
        >>> from assay.stl import signal
        >>> phi = (signal("x") > 0) & (signal("y") > 0) & (signal("z") > 0)
        >>> len(phi.children), str(phi)
        (3, 'x > 0 & y > 0 & z > 0')
    """

    children: tuple[Formula, ...]
    _level: ClassVar[int] = _AND

    def __post_init__(self) -> None:
        object.__setattr__(self, "children", _flatten(And, self.children, "And"))

    def children_of(self) -> tuple[Formula, ...]:
        return self.children

    @property
    def horizon(self) -> float | None:
        return _max_horizon(self.children)

    def __str__(self) -> str:
        return " & ".join(_wrap(child, _AND) for child in self.children)


@dataclass(frozen=True)
class Or(Formula):
    """Disjunction of two or more formulas: robustness max of the children's. Nested Ors
    flatten into one.

    Example:
        >>> from assay.stl import signal
        >>> print((signal("x") > 0) | (signal("y") > 0) & (signal("z") > 0))
        x > 0 | y > 0 & z > 0
    """

    children: tuple[Formula, ...]
    _level: ClassVar[int] = _OR

    def __post_init__(self) -> None:
        object.__setattr__(self, "children", _flatten(Or, self.children, "Or"))

    def children_of(self) -> tuple[Formula, ...]:
        return self.children

    @property
    def horizon(self) -> float | None:
        return _max_horizon(self.children)

    def __str__(self) -> str:
        return " | ".join(_wrap(child, _OR) for child in self.children)


def _check_interval(interval: object, name: str) -> None:
    if not isinstance(interval, Interval):
        raise ValueError(f"{name}'s interval must be an Interval, got {interval!r}")


@dataclass(frozen=True)
class Always(Formula):
    """G[a,b] child: robustness at t the min of the child's over [t + a, t + b].

    Example:
        >>> from assay.stl import Always, Interval, signal
        >>> print(Always(signal("x") > 0, Interval(0, 3)))
        G[0,3](x > 0)
    """

    child: Formula
    interval: Interval = field(default=UNBOUNDED)
    _level: ClassVar[int] = _UNARY

    def __post_init__(self) -> None:
        _formula(self.child, "Always")
        _check_interval(self.interval, "Always")

    def children_of(self) -> tuple[Formula, ...]:
        return (self.child,)

    @property
    def temporal(self) -> bool:
        return True

    @property
    def horizon(self) -> float | None:
        return _later(self.interval, self.child.horizon)

    def __str__(self) -> str:
        return f"G{interval_text(self.interval)}({self.child})"


@dataclass(frozen=True)
class Eventually(Formula):
    """F[a,b] child: robustness at t the max of the child's over [t + a, t + b].

    Example:
        >>> from assay.stl import Eventually, signal
        >>> print(Eventually(signal("goal_distance") < 0.1))
        F(goal_distance < 0.1)
    """

    child: Formula
    interval: Interval = field(default=UNBOUNDED)
    _level: ClassVar[int] = _UNARY

    def __post_init__(self) -> None:
        _formula(self.child, "Eventually")
        _check_interval(self.interval, "Eventually")

    def children_of(self) -> tuple[Formula, ...]:
        return (self.child,)

    @property
    def temporal(self) -> bool:
        return True

    @property
    def horizon(self) -> float | None:
        return _later(self.interval, self.child.horizon)

    def __str__(self) -> str:
        return f"F{interval_text(self.interval)}({self.child})"


@dataclass(frozen=True)
class Until(Formula):
    """left U[a,b] right: right holds at some t' in [t + a, t + b] and left holds at every
    sample from t up to, not including, t'.

    Example:
        >>> from assay.stl import Interval, Until, signal
        >>> print(Until(signal("x") > 0, signal("y") > 0, Interval(0, 5)))
        x > 0 U[0,5] y > 0
    """

    left: Formula
    right: Formula
    interval: Interval = field(default=UNBOUNDED)
    _level: ClassVar[int] = _UNTIL

    def __post_init__(self) -> None:
        _formula(self.left, "Until")
        _formula(self.right, "Until")
        _check_interval(self.interval, "Until")

    def children_of(self) -> tuple[Formula, ...]:
        return (self.left, self.right)

    @property
    def temporal(self) -> bool:
        return True

    @property
    def horizon(self) -> float | None:
        return _later(self.interval, _max_horizon((self.left, self.right)))

    def __str__(self) -> str:
        operator = f"U{interval_text(self.interval)}"
        return f"{_wrap(self.left, _UNTIL)} {operator} {_wrap(self.right, _UNTIL)}"


def interval_text(interval: Interval) -> str:
    """An operator's interval as written after G, F or U: nothing when [0, inf]."""
    return "" if interval == UNBOUNDED else str(interval)


def _check_name(name: object) -> None:
    if not isinstance(name, str) or not NAME.match(name):
        raise ValueError(
            f"a signal's name must be an identifier ([A-Za-z_][A-Za-z0-9_]*), got {name!r}"
        )
    if name in KEYWORDS:
        raise ValueError(
            f"{name!r} is an operator of the text syntax (G, F, U); name the signal otherwise"
        )


@dataclass(frozen=True)
class Signal:
    """A named signal; compare it with a real number to get a `Predicate`. Made by `signal`."""

    name: str

    def __post_init__(self) -> None:
        _check_name(self.name)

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


def implies(antecedent: Formula, consequent: Formula) -> Or:
    """`antecedent -> consequent`, that is `~antecedent | consequent`.

    Example:
        >>> from assay.stl import implies, signal
        >>> print(implies(signal("near") > 0, signal("speed") < 0.5))
        !(near > 0) | speed < 0.5
    """
    return Or((Not(_formula(antecedent, "implies")), _formula(consequent, "implies")))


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
