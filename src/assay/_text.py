"""What assay's two small languages share: STL formulas (`assay.stl`) and risk measures
(`assay.risk`) read and write their numbers the same way, cut their text into tokens with the
same scanner, walk the tokens with the same parser cursor and point at a parse error the same
way."""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

__all__ = ["Parser", "Token", "format_number", "parse_error", "real", "tokens"]


def real(value: object, what: str) -> float:
    """`value` as a finite float, or a ValueError naming `what`.

    Example:
        >>> real(3, "a weight")
        3.0
        >>> real(float("nan"), "a weight")
        Traceback (most recent call last):
            ...
        ValueError: a weight must be finite, got nan
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{what} must be a real number, got {value!r} ({type(value).__name__})")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{what} must be finite, got {value!r}")
    return number


def format_number(value: float) -> str:
    """The shortest text that reads back as `value` (integers without a trailing '.0').

    Example:
        >>> format_number(3.0), format_number(0.1), format_number(1e-07)
        ('3', '0.1', '1e-07')
    """
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


def parse_error(text: str, offset: int, expected: str, found: str) -> ValueError:
    """ "expected X at column C, found Y", with the line and a caret under the column.

    Example:
        >>> print(parse_error("mean +", 6, "a term", "the end"))
        expected a term at column 7, found the end:
            mean +
                  ^
    """
    start = text.rfind("\n", 0, offset) + 1
    end = text.find("\n", offset)
    line = text[start : None if end < 0 else end]
    column = offset - start + 1
    where = f"column {column}"
    if "\n" in text:
        where = f"line {text.count(chr(10), 0, offset) + 1}, {where}"
    return ValueError(
        f"expected {expected} at {where}, found {found}:\n    {line}\n    {' ' * (column - 1)}^"
    )


@dataclass(frozen=True)
class Token:
    """A piece of a language's text: its kind, its text and where it starts (0-based).

    The kind is the name of the pattern's group that matched it, "other" for a character that
    no group matches, or "end" for the empty token after the last.
    """

    kind: str
    text: str
    offset: int


def tokens(text: str, pattern: re.Pattern[str]) -> list[Token]:
    """`text` cut into tokens by `pattern`, one named group per kind, spaces dropped.

    At each offset `pattern` is matched; a match of the group "space" is skipped, any other
    becomes a token of its group's kind, and a character that no group matches becomes a
    token of kind "other" (the parser says what it expected there). A token of kind "end"
    follows the last.

    Example:
        >>> pattern = re.compile(r"(?P<space>\\s+)|(?P<number>\\d+)|(?P<symbol>[+*])")
        >>> [(token.kind, token.text) for token in tokens("2 * 3 $", pattern)]
        [('number', '2'), ('symbol', '*'), ('number', '3'), ('other', '$'), ('end', '')]
    """
    found: list[Token] = []
    offset = 0
    while offset < len(text):
        match = pattern.match(text, offset)
        if match is None:
            found.append(Token("other", text[offset], offset))
            offset += 1
            continue
        if match.lastgroup != "space":
            assert match.lastgroup is not None
            found.append(Token(match.lastgroup, match.group(), offset))
        offset = match.end()
    found.append(Token("end", "", len(text)))
    return found


class Parser:
    """A recursive-descent parser's place in a list of tokens; a language adds its grammar.

    `nouns` says how an error names a token of a kind whose text varies ("a number '3'");
    a token of any other kind is named by its text, and the end as "end of text".

    Example:
        >>> pattern = re.compile(r"(?P<space>\\s+)|(?P<number>\\d+)|(?P<symbol>[+])")
        >>> class Sum(Parser):
        ...     nouns = {"number": "the number"}
        ...     def total(self) -> int:
        ...         value = int(self.take("number", "a number").text)
        ...         while self.accept("+"):
        ...             value += int(self.take("number", "a number after '+'").text)
        ...         if self.token.kind != "end":
        ...             raise self.fail("'+' or end of text")
        ...         return value
        >>> Sum("1 + 2 + 3", tokens("1 + 2 + 3", pattern)).total()
        6
        >>> Sum("1 + 2 3", tokens("1 + 2 3", pattern)).total()
        Traceback (most recent call last):
            ...
        ValueError: expected '+' or end of text at column 7, found the number '3':
            1 + 2 3
                  ^
    """

    nouns: ClassVar[Mapping[str, str]] = {}

    def __init__(self, text: str, tokens: list[Token]) -> None:
        self.text = text
        self.tokens = tokens
        self.index = 0

    @property
    def token(self) -> Token:
        """The next token, not yet taken."""
        return self.tokens[self.index]

    def describe(self, token: Token) -> str:
        """How an error names `token`: "end of text", "a number '3'", or its text."""
        if token.kind == "end":
            return "end of text"
        if token.kind in self.nouns:
            return f"{self.nouns[token.kind]} {token.text!r}"
        return repr(token.text)

    def fail(self, expected: str, token: Token | None = None) -> ValueError:
        """The error "expected `expected`" at `token` (by default the next one)."""
        token = self.token if token is None else token
        return parse_error(self.text, token.offset, expected, self.describe(token))

    def accept(self, *texts: str) -> Token | None:
        """Takes the next token if it is a symbol or keyword among `texts`, else None."""
        token = self.token
        if token.kind in ("symbol", "keyword") and token.text in texts:
            self.index += 1
            return token
        return None

    def expect(self, text: str, expected: str | None = None) -> Token:
        """Takes the symbol or keyword `text`, or fails expecting `expected` (or `text`)."""
        token = self.accept(text)
        if token is None:
            raise self.fail(expected or repr(text))
        return token

    def take(self, kind: str, expected: str) -> Token:
        """Takes the next token if it is of `kind`, else fails expecting `expected`."""
        token = self.token
        if token.kind != kind:
            raise self.fail(expected)
        self.index += 1
        return token
