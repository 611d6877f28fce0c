"""The text syntax of STL formulas, read by a small recursive-descent parser.

Grammar, loosest binding first (`->` is right-associative, so is `U`):

    formula   := or ('->' formula)?
    or        := and ('|' and)*
    and       := until ('&' until)*
    until     := unary (U interval? until)?
    unary     := '!' unary | G interval? unary | F interval? unary | atom
    atom      := '(' formula ')' | name op number | number op name
    interval  := '[' number ',' (number | 'inf') ']'
    op        := '>' | '>=' | '<' | '<='

Names are identifiers other than G, F and U; numbers are decimal with an optional sign and
exponent; interval bounds are non-negative. `G` and `F` without an interval, and `U` without
one, run to the end of the trace.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from assay._text import parse_error
from assay.stl.formula import (
    KEYWORDS,
    Always,
    And,
    Eventually,
    Formula,
    Interval,
    Not,
    Or,
    Predicate,
    Until,
    format_number,
    implies,
)

__all__ = ["parse"]

_TOKEN = re.compile(
    r"""
    (?P<space>\s+)
  | (?P<number>[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)
  | (?P<name>[A-Za-z_][A-Za-z0-9_]*)
  | (?P<symbol>->|>=|<=|[><&|!()\[\],])
    """,
    re.VERBOSE,
)
_MIRROR = {">": "<", ">=": "<=", "<": ">", "<=": ">="}
_DESCRIBE = {"number": "a number", "name": "a signal name", "end": "end of text"}


@dataclass(frozen=True)
class _Token:
    kind: str  # "number", "name", "keyword", "symbol" or "end"
    text: str
    offset: int


def _tokens(text: str) -> list[_Token]:
    tokens: list[_Token] = []
    offset = 0
    while offset < len(text):
        # "x->y" is x, ->, y: an arrow is never the sign of a number.
        if text.startswith("->", offset):
            tokens.append(_Token("symbol", "->", offset))
            offset += 2
            continue
        found = _TOKEN.match(text, offset)
        if found is None:
            raise parse_error(text, offset, "a name, a number or an operator", f"{text[offset]!r}")
        kind = found.lastgroup
        assert kind is not None
        if kind != "space":
            word = found.group()
            if kind == "name" and word in KEYWORDS:
                kind = "keyword"
            tokens.append(_Token(kind, word, offset))
        offset = found.end()
    tokens.append(_Token("end", "", len(text)))
    return tokens


class _Parser:
    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens = _tokens(text)
        self.index = 0

    @property
    def token(self) -> _Token:
        return self.tokens[self.index]

    def fail(self, expected: str, token: _Token | None = None) -> ValueError:
        token = self.token if token is None else token
        found = _DESCRIBE["end"] if token.kind == "end" else repr(token.text)
        if token.kind in ("number", "name"):
            found = f"{_DESCRIBE[token.kind]} {token.text!r}"
        return parse_error(self.text, token.offset, expected, found)

    def accept(self, *texts: str) -> _Token | None:
        if self.token.kind in ("symbol", "keyword") and self.token.text in texts:
            token = self.token
            self.index += 1
            return token
        return None

    def expect(self, text: str) -> _Token:
        token = self.accept(text)
        if token is None:
            raise self.fail(repr(text))
        return token

    def formula(self) -> Formula:
        left = self.disjunction()
        if self.accept("->"):
            return implies(left, self.formula())
        return left

    def disjunction(self) -> Formula:
        children = [self.conjunction()]
        while self.accept("|"):
            children.append(self.conjunction())
        return children[0] if len(children) == 1 else Or(tuple(children))

    def conjunction(self) -> Formula:
        children = [self.until()]
        while self.accept("&"):
            children.append(self.until())
        return children[0] if len(children) == 1 else And(tuple(children))

    def until(self) -> Formula:
        left = self.unary()
        if self.accept("U"):
            interval = self.interval()
            return Until(left, self.until(), interval)
        return left

    def unary(self) -> Formula:
        if self.accept("!"):
            return Not(self.unary())
        operator = self.accept("G", "F")
        if operator is not None:
            interval = self.interval()
            child = self.unary()
            return Always(child, interval) if operator.text == "G" else Eventually(child, interval)
        return self.atom()

    def interval(self) -> Interval:
        if self.accept("[") is None:
            return Interval(0.0, None)
        start = self.bound("a non-negative number")
        self.expect(",")
        end_token = self.token
        end: float | None = None
        if end_token.kind == "name" and end_token.text == "inf":
            self.index += 1
        else:
            end = self.bound("a non-negative number or inf")
            if end < start:
                raise self.fail(f"an end >= the start {format_number(start)}", end_token)
        self.expect("]")
        return Interval(start, end)

    def bound(self, what: str) -> float:
        if self.token.kind != "number" or self.token.text.startswith("-"):
            raise self.fail(what)
        return self.number()

    def atom(self) -> Formula:
        token = self.token
        if self.accept("("):
            inner = self.formula()
            self.expect(")")
            return inner
        if token.kind == "name":
            self.index += 1
            op = self.comparison()
            threshold = self.number()
            return Predicate(token.text, op, threshold)
        if token.kind == "number":
            threshold = self.number()
            op = self.comparison()
            name = self.token
            if name.kind != "name":
                raise self.fail("a signal name")
            self.index += 1
            return Predicate(name.text, _MIRROR[op], threshold)
        raise self.fail("a formula (a predicate such as x > 0, '(', '!', 'G' or 'F')")

    def comparison(self) -> str:
        token = self.accept(">", ">=", "<", "<=")
        if token is None:
            raise self.fail("a comparison ('>', '>=', '<' or '<=')")
        return token.text

    def number(self) -> float:
        token = self.token
        if token.kind != "number":
            raise self.fail("a number")
        value = float(token.text)
        if value in (float("inf"), float("-inf")):
            raise self.fail("a finite number")
        self.index += 1
        return value


def parse(text: str) -> Formula:
    """Reads a formula written in the text syntax (the module's docstring has the grammar).

    `parse(str(formula)) == formula` for every formula.

    Args:
        text: the formula, e.g. "G[0,3](clearance > 0.2) & F[0,6](goal_distance < 0.1)".

    Returns:
        The `Formula`.

    Raises:
        ValueError: the text is not a formula; the message gives the column (1-based), what
            was expected there and the text with a caret under the place.

    Example:
        >>> from assay.stl import parse
        >>> phi = parse("G[0,3](clearance > 0.2) & F[0,6](goal_distance < 0.1)")
        >>> phi.horizon, sorted(phi.signals)
        (6.0, ['clearance', 'goal_distance'])
        >>> print(parse("near > 0 -> speed < 0.5"))
        !(near > 0) | speed < 0.5
    """
    if not isinstance(text, str):
        raise ValueError(f"parse reads a formula's text (a str), got {type(text).__name__}")
    parser = _Parser(text)
    formula = parser.formula()
    if parser.token.kind != "end":
        raise parser.fail("an operator ('&', '|', '->', 'U') or end of text")
    return formula
