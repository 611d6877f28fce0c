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
from collections.abc import Mapping
from typing import ClassVar

from assay._text import Parser, Token, format_number, parse_error, tokens
from assay.stl import formula as stl

__all__ = ["parse"]

# "x->y" is x, ->, y: a sign starts a number only before a digit or a point.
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


def _tokens(text: str) -> list[Token]:
    """The tokens of a formula, G, F and U of kind "keyword"; a character of no token fails."""
    found = tokens(text, _TOKEN)
    for token in found:
        if token.kind == "other":
            raise parse_error(
                text, token.offset, "a name, a number or an operator", repr(token.text)
            )
    return [
        Token("keyword", token.text, token.offset)
        if token.kind == "name" and token.text in stl.KEYWORDS
        else token
        for token in found
    ]


class _Parser(Parser):
    nouns: ClassVar[Mapping[str, str]] = {"number": "a number", "name": "a signal name"}

    def __init__(self, text: str) -> None:
        super().__init__(text, _tokens(text))

    def formula(self) -> stl.Formula:
        left = self.disjunction()
        if self.accept("->"):
            return stl.implies(left, self.formula())
        return left

    def disjunction(self) -> stl.Formula:
        children = [self.conjunction()]
        while self.accept("|"):
            children.append(self.conjunction())
        return children[0] if len(children) == 1 else stl.Or(tuple(children))

    def conjunction(self) -> stl.Formula:
        children = [self.until()]
        while self.accept("&"):
            children.append(self.until())
        return children[0] if len(children) == 1 else stl.And(tuple(children))

    def until(self) -> stl.Formula:
        left = self.unary()
        if self.accept("U"):
            interval = self.interval()
            return stl.Until(left, self.until(), interval)
        return left

    def unary(self) -> stl.Formula:
        if self.accept("!"):
            return stl.Not(self.unary())
        operator = self.accept("G", "F")
        if operator is not None:
            interval = self.interval()
            child = self.unary()
            if operator.text == "G":
                return stl.Always(child, interval)
            return stl.Eventually(child, interval)
        return self.atom()

    def interval(self) -> stl.Interval:
        if self.accept("[") is None:
            return stl.Interval(0.0, None)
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
        return stl.Interval(start, end)

    def bound(self, what: str) -> float:
        if self.token.kind != "number" or self.token.text.startswith("-"):
            raise self.fail(what)
        return self.number()

    def atom(self) -> stl.Formula:
        token = self.token
        if self.accept("("):
            inner = self.formula()
            self.expect(")")
            return inner
        if token.kind == "name":
            self.index += 1
            op = self.comparison()
            threshold = self.number()
            return stl.Predicate(token.text, op, threshold)
        if token.kind == "number":
            threshold = self.number()
            op = self.comparison()
            name = self.take("name", "a signal name")
            return stl.Predicate(name.text, _MIRROR[op], threshold)
        raise self.fail("a formula (a predicate such as x > 0, '(', '!', 'G' or 'F')")

    def comparison(self) -> str:
        token = self.accept(">", ">=", "<", "<=")
        if token is None:
            raise self.fail("a comparison ('>', '>=', '<' or '<=')")
        return token.text

    def number(self) -> float:
        token = self.take("number", "a number")
        value = float(token.text)
        if value in (float("inf"), float("-inf")):
            raise self.fail("a finite number", token)
        return value


def parse(text: str) -> stl.Formula:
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
