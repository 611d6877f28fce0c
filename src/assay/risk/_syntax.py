"""The text syntax of risk measures, read by a small recursive-descent parser.

    risk     := weighted ('+' weighted)*
    weighted := number '*' term | term ('*' number)?
    term     := 'mean' ('(' metric ')')? | 'variance' ('(' metric ')')?
              | 'cvar' '(' number (',' metric)? (',' 'smooth' '=' number)? ')'

`weighted_terms` reads a risk's (weight, term) pairs, `term` one term (a key of a `[risk]`
table); `assay.risk.parse_risk` makes the `Risk`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import ClassVar

from assay._text import Parser, Token, tokens
from assay.risk.terms import CVaR, Mean, Term, Variance

__all__ = ["term", "weighted_terms"]

_TOKEN = re.compile(
    r"""
    (?P<space>\s+)
  | (?P<number>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)
  | (?P<name>[A-Za-z_][A-Za-z0-9_]*)
  | (?P<symbol>[-+*(),=/])
    """,
    re.VERBOSE,
)
_TERMS = "a term (mean, variance or cvar(alpha))"


class _Parser(Parser):
    nouns: ClassVar[Mapping[str, str]] = {"number": "the number", "name": "the name"}

    def __init__(self, text: str) -> None:
        super().__init__(text, tokens(text, _TOKEN))

    def number(self, expected: str) -> tuple[float, Token]:
        token = self.take("number", expected)
        return float(token.text), token

    def risk(self) -> tuple[tuple[float, Term], ...]:
        pairs = [self.weighted()]
        while self.accept("+"):
            pairs.append(self.weighted())
        if self.token.kind != "end":
            raise self.fail("'+' or end of text")
        return tuple(pairs)

    def only_term(self) -> Term:
        term = self.term()
        if self.token.kind != "end":
            raise self.fail("end of text (a key is one term; its weight is the value)")
        return term

    def weighted(self) -> tuple[float, Term]:
        if self.token.kind == "number":
            weight = self.weight()
            self.expect("*", "'*' after a weight (0.1*variance)")
            return weight, self.term()
        term = self.term()
        if self.accept("*"):
            return self.weight(), term
        if self.token.kind != "end" and self.token.text != "+":
            raise self.fail("'*', '+' or end of text")
        return 1.0, term

    def weight(self) -> float:
        value, token = self.number("a weight (a number >= 0)")
        if not math.isfinite(value):
            raise self.fail("a finite weight", token)
        return value

    def term(self) -> Term:
        token = self.token
        if token.kind != "name" or token.text not in ("mean", "variance", "cvar"):
            raise self.fail(_TERMS)
        self.index += 1
        if token.text == "cvar":
            return self.cvar()
        metric = "cost"
        if self.accept("("):
            metric = self.take("name", "a metric name").text
            self.expect(")")
        return Mean(metric) if token.text == "mean" else Variance(metric)

    def cvar(self) -> CVaR:
        self.expect("(", "'(' (cvar takes its level: cvar(0.99))")
        alpha, alpha_token = self.number("alpha, a number in (0, 1)")
        if not 0.0 < alpha < 1.0:
            raise self.fail("alpha, a number in (0, 1)", alpha_token)
        metric, smooth = "cost", None
        if self.accept(","):
            name = self.take("name", "a metric name or smooth=tau")
            if name.text == "smooth" and self.accept("="):
                smooth = self.temperature()
            else:
                metric = name.text
                if self.accept(","):
                    keyword = self.take("name", "smooth=tau")
                    if keyword.text != "smooth":
                        raise self.fail("smooth=tau", keyword)
                    self.expect("=")
                    smooth = self.temperature()
        self.expect(")", "',' or ')'" if smooth is None else "')'")
        return CVaR(alpha, metric, smooth)

    def temperature(self) -> float:
        tau, token = self.number("a temperature (a number > 0)")
        if not 0.0 < tau < math.inf:
            raise self.fail("a temperature (a finite number > 0)", token)
        return tau


def weighted_terms(text: str) -> tuple[tuple[float, Term], ...]:
    """The (weight, term) pairs of a risk's text, in the order written.

    Example:
        >>> weighted_terms("mean + 0.1*variance")
        ((1.0, Mean(metric='cost')), (0.1, Variance(metric='cost')))
    """
    return _Parser(text).risk()


def term(text: str) -> Term:
    """The one term of `text` (a key of a `[risk]` table, whose value is the weight).

    Example:
        >>> term("cvar(0.99, max_estimation_error)")
        CVaR(alpha=0.99, metric='max_estimation_error', smooth=None)
    """
    return _Parser(text).only_term()
