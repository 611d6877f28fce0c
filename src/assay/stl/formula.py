"""The formulas of signal temporal logic as small immutable values.

A formula is built from predicates on named signals (`Predicate`), the boolean operators `And`,
`Or`, `Not` (written `&`, `|`, `~`) and the temporal operators `Always`, `Eventually` and
`Until`, each over an `Interval` of time. Formulas are frozen dataclasses: hashable, compared by
value, and printed (`str`) in the text syntax that `assay.stl.parse` reads back. The Python way
to write predicates and temporal operators, `signal("clearance") > 0.2` and
`always[0, 3](...)`, is in `assay.stl.builders`.

Users import the formulas and `implies` from `assay.stl`, whose `__all__` lists them; the other
module-level names here (`Temporal`, `UNBOUNDED`, `KEYWORDS`, `check_name`, ...) serve the
package's other modules.
"""

from __future__ import annotations

import abc
import re
from dataclasses import dataclass, field
from typing import ClassVar, NoReturn

from assay._text import format_number, real

NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
KEYWORDS = frozenset({"G", "F", "U"})
OPERATORS = (">", ">=", "<", "<=")

# Binding strength in the text syntax, loosest first; `->` (0) is not a node of its own.
_OR, _AND, _UNTIL, _UNARY, _ATOM = 1, 2, 3, 4, 5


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
        return And((self, operand(other, "&")))

    def __rand__(self, other: Formula) -> And:
        return And((operand(other, "&"), self))

    def __or__(self, other: Formula) -> Or:
        return Or((self, operand(other, "|")))

    def __ror__(self, other: Formula) -> Or:
        return Or((operand(other, "|"), self))

    def __invert__(self) -> Not:
        return Not(self)

    def __bool__(self) -> NoReturn:
        raise TypeError(
            f"a formula has no truth value of its own ({self}): combine formulas with "
            "&, | and ~ rather than and, or and not, and write 0 < x < 1 as "
            "(signal('x') > 0) & (signal('x') < 1)"
        )


def operand(value: object, where: str) -> Formula:
    """`value`, checked to be a formula that `where` (an operator's name) combines."""
    if not isinstance(value, Formula):
        raise ValueError(
            f"{where} combines formulas, got {value!r} ({type(value).__name__}); build one "
            "with signal(name) > threshold or assay.stl.parse"
        )
    return value


def check_name(name: object) -> None:
    """Raises a ValueError unless `name` can name a signal: an identifier other than G, F, U."""
    if not isinstance(name, str) or not NAME.match(name):
        raise ValueError(
            f"a signal's name must be an identifier ([A-Za-z_][A-Za-z0-9_]*), got {name!r}"
        )
    if name in KEYWORDS:
        raise ValueError(
            f"{name!r} is an operator of the text syntax (G, F, U); name the signal otherwise"
        )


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
        check_name(self.signal)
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
        operand(self.child, "Not")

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
        operand(child, name)
        flat.extend(child.children if isinstance(child, kind) else (child,))  # type: ignore[attr-defined]
    if len(flat) < 2:
        raise ValueError(f"{name} needs at least two children, got {len(flat)}: {children!r}")
    return tuple(flat)


@dataclass(frozen=True)
class _Junction(Formula):
    """And or Or: two or more children, with nested nodes of the same kind flattened into one."""

    children: tuple[Formula, ...]
    _joiner: ClassVar[str]

    def __post_init__(self) -> None:
        kind = type(self)
        object.__setattr__(self, "children", _flatten(kind, self.children, kind.__name__))

    def children_of(self) -> tuple[Formula, ...]:
        return self.children

    @property
    def horizon(self) -> float | None:
        return _max_horizon(self.children)

    def __str__(self) -> str:
        return self._joiner.join(_wrap(child, self._level) for child in self.children)


@dataclass(frozen=True)
class And(_Junction):
    """Conjunction of two or more formulas: robustness min of the children's. Nested Ands
    flatten into one (`a & b & c` is one And of three children).

    Example:
        >>> from assay.stl import signal
        >>> phi = (signal("x") > 0) & (signal("y") > 0) & (signal("z") > 0)
        >>> len(phi.children), str(phi)
        (3, 'x > 0 & y > 0 & z > 0')
    """

    _level: ClassVar[int] = _AND
    _joiner: ClassVar[str] = " & "


@dataclass(frozen=True)
class Or(_Junction):
    """Disjunction of two or more formulas: robustness max of the children's. Nested Ors
    flatten into one.

    Example:
        >>> from assay.stl import signal
        >>> print((signal("x") > 0) | (signal("y") > 0) & (signal("z") > 0))
        x > 0 | y > 0 & z > 0
    """

    _level: ClassVar[int] = _OR
    _joiner: ClassVar[str] = " | "


def _check_interval(interval: object, name: str) -> None:
    if not isinstance(interval, Interval):
        raise ValueError(f"{name}'s interval must be an Interval, got {interval!r}")


class Temporal(Formula):
    """A temporal operator, `Always`, `Eventually` or `Until`: it reads its children over its
    `interval` of time after each t.

    Example:
        >>> from assay.stl import always, signal
        >>> always[0, 3](signal("x") > 0).operator
        'G[0,3]'
    """

    interval: Interval
    letter: ClassVar[str]

    @property
    def temporal(self) -> bool:
        return True

    @property
    def operator(self) -> str:
        """The operator as the text syntax writes it: its letter, then its interval unless
        that is [0, inf] (`G[0,3]`, `F`, `U[0,5]`)."""
        return self.letter + ("" if self.interval == UNBOUNDED else str(self.interval))


@dataclass(frozen=True)
class _OneChild(Temporal):
    """Always or Eventually: one child, read over the interval."""

    child: Formula
    interval: Interval = field(default=UNBOUNDED)
    _level: ClassVar[int] = _UNARY

    def __post_init__(self) -> None:
        operand(self.child, type(self).__name__)
        _check_interval(self.interval, type(self).__name__)

    def children_of(self) -> tuple[Formula, ...]:
        return (self.child,)

    @property
    def horizon(self) -> float | None:
        return _later(self.interval, self.child.horizon)

    def __str__(self) -> str:
        return f"{self.operator}({self.child})"


@dataclass(frozen=True)
class Always(_OneChild):
    """G[a,b] child: robustness at t the min of the child's over [t + a, t + b].

    Example:
        >>> from assay.stl import Always, Interval, signal
        >>> print(Always(signal("x") > 0, Interval(0, 3)))
        G[0,3](x > 0)
    """

    letter: ClassVar[str] = "G"


@dataclass(frozen=True)
class Eventually(_OneChild):
    """F[a,b] child: robustness at t the max of the child's over [t + a, t + b].

    Example:
        >>> from assay.stl import Eventually, signal
        >>> print(Eventually(signal("goal_distance") < 0.1))
        F(goal_distance < 0.1)
    """

    letter: ClassVar[str] = "F"


@dataclass(frozen=True)
class Until(Temporal):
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
    letter: ClassVar[str] = "U"
    _level: ClassVar[int] = _UNTIL

    def __post_init__(self) -> None:
        operand(self.left, "Until")
        operand(self.right, "Until")
        _check_interval(self.interval, "Until")

    def children_of(self) -> tuple[Formula, ...]:
        return (self.left, self.right)

    @property
    def horizon(self) -> float | None:
        return _later(self.interval, _max_horizon((self.left, self.right)))

    def __str__(self) -> str:
        return f"{_wrap(self.left, _UNTIL)} {self.operator} {_wrap(self.right, _UNTIL)}"


def implies(antecedent: Formula, consequent: Formula) -> Or:
    """`antecedent -> consequent`, that is `~antecedent | consequent`.

    Example:
        >>> from assay.stl import implies, signal
        >>> print(implies(signal("near") > 0, signal("speed") < 0.5))
        !(near > 0) | speed < 0.5
    """
    return Or((Not(operand(antecedent, "implies")), operand(consequent, "implies")))
