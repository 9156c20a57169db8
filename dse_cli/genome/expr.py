"""The guard-expression language: a tiny tokenizer and recursive-descent parser.

A guard is ``VARIABLE OP NUMBER`` (``front < 0.35``); with ``long_bool`` it may also combine
comparisons with ``not`` / ``and`` / ``or`` (that precedence, tightest first) and parentheses.
Nothing is ever evaluated as Python: guards become a small AST and then nested closures.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple, Union

from dse_cli.errors import GenomeError, closest

MAX_LENGTH = 1000
MAX_DEPTH = 32
OPERATORS = ("<", "<=", ">", ">=")
KEYWORDS = ("and", "or", "not")
_OP_TEXT = "<, <=, > or >="


class GuardError(GenomeError):
    """A guard that does not parse; ``column`` is the 1-based column of the offending token."""

    def __init__(self, message: str, column: int) -> None:
        super().__init__(message)
        self.column = column


@dataclass(frozen=True)
class Compare:
    var: str
    op: str
    value: float


@dataclass(frozen=True)
class And:
    left: Expr
    right: Expr


@dataclass(frozen=True)
class Or:
    left: Expr
    right: Expr


@dataclass(frozen=True)
class Not:
    operand: Expr


Expr = Union[Compare, And, Or, Not]


class _Token(NamedTuple):
    kind: str  # "name", "num", "op", "(", ")", "end"
    text: str
    col: int


_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_SPACE = " \t\r\n"


def _show_char(ch: str) -> str:
    if " " < ch < "\x7f":
        return f"'{ch}'"
    return f"{ch!r} (U+{ord(ch):04X})"


def _tokenize(text: str) -> Iterator[_Token]:
    """Tokens left to right; an error is raised only when the bad token is reached."""
    i = 0
    while i < len(text):
        ch = text[i]
        col = i + 1
        if ch in _SPACE:
            i += 1
            continue
        m = _NAME.match(text, i) or _NUMBER.match(text, i)
        if m:
            after = text[m.end() : m.end() + 1]
            if after > "\x7f":  # a lookalike glued to a word: report it, not an unknown name
                raise GuardError(
                    f"unexpected character {_show_char(after)} at column {m.end() + 1}", m.end() + 1
                )
            kind = "name" if _NAME.match(m.group()) else "num"
            yield _Token(kind, m.group(), col)
            i = m.end()
        elif ch in "<>":
            op = text[i : i + 2] if text[i + 1 : i + 2] == "=" else ch
            yield _Token("op", op, col)
            i += len(op)
        elif ch in "()":
            yield _Token(ch, ch, col)
            i += 1
        elif ch in "=!":
            bad = text[i : i + 2] if text[i + 1 : i + 2] == "=" else ch
            raise GuardError(f"unexpected '{bad}' at column {col}; use {_OP_TEXT}", col)
        else:
            raise GuardError(f"unexpected character {_show_char(ch)} at column {col}", col)
    yield _Token("end", "", len(text) + 1)


def _describe(tok: _Token) -> str:
    return "end of guard" if tok.kind == "end" else f"'{tok.text}'"


class _Parser:
    # Every check on the current token happens before advance() tokenizes the next one, so the
    # first error reported is the leftmost.
    def __init__(self, tokens: Iterator[_Token], variables: Collection[str], long_bool: bool) -> None:
        self.tokens = tokens
        self.current = next(tokens)
        self.variables = variables
        self.long_bool = long_bool

    def peek(self) -> _Token:
        return self.current

    def advance(self) -> None:
        self.current = next(self.tokens, self.current)  # the "end" token repeats

    def at_keyword(self, word: str) -> bool:
        tok = self.peek()
        return tok.kind == "name" and tok.text == word

    def need_long_bool(self, tok: _Token) -> None:
        if not self.long_bool:
            raise GuardError(
                f"'{tok.text}' at column {tok.col} needs enable_long_bool "
                "(without it a guard is one comparison like 'front < 0.35')",
                tok.col,
            )

    def deeper(self, tok: _Token, depth: int) -> int:
        if depth + 1 > MAX_DEPTH:
            raise GuardError(
                f"guard nests deeper than {MAX_DEPTH} levels of parentheses and 'not' at column {tok.col}",
                tok.col,
            )
        return depth + 1

    def guard(self) -> Expr:
        if self.peek().kind == "end":
            raise GuardError("empty guard at column 1; expected a comparison like 'front < 0.35'", 1)
        expr = self.or_expr(0)
        tok = self.peek()
        if tok.kind != "end":
            if tok.kind == "name" and tok.text in KEYWORDS:
                self.need_long_bool(tok)
            raise GuardError(f"unexpected {_describe(tok)} at column {tok.col}", tok.col)
        return expr

    def or_expr(self, depth: int) -> Expr:
        left = self.and_expr(depth)
        while self.at_keyword("or"):
            self.need_long_bool(self.peek())
            self.advance()
            left = Or(left, self.and_expr(depth))
        return left

    def and_expr(self, depth: int) -> Expr:
        left = self.not_expr(depth)
        while self.at_keyword("and"):
            self.need_long_bool(self.peek())
            self.advance()
            left = And(left, self.not_expr(depth))
        return left

    def not_expr(self, depth: int) -> Expr:
        if self.at_keyword("not"):
            tok = self.peek()
            self.need_long_bool(tok)
            depth = self.deeper(tok, depth)
            self.advance()
            return Not(self.not_expr(depth))
        return self.atom(depth)

    def atom(self, depth: int) -> Expr:
        tok = self.peek()
        if tok.kind != "(":
            return self.comparison()
        self.need_long_bool(tok)
        depth = self.deeper(tok, depth)
        self.advance()
        expr = self.or_expr(depth)
        close = self.peek()
        if close.kind != ")":
            raise GuardError(
                f"expected ')' at column {close.col} to close the '(' at column {tok.col}, "
                f"found {_describe(close)}",
                close.col,
            )
        self.advance()
        return expr

    def comparison(self) -> Compare:
        tok = self.peek()
        if tok.kind != "name" or tok.text in KEYWORDS:
            raise GuardError(
                f"unexpected {_describe(tok)} at column {tok.col}; expected a variable as in 'front < 0.35'",
                tok.col,
            )
        if tok.text not in self.variables:
            known = sorted(self.variables)
            raise GuardError(
                f"unknown variable '{tok.text}' at column {tok.col}; known: {', '.join(known)}"
                + closest(tok.text, known),
                tok.col,
            )
        self.advance()
        op = self.peek()
        if op.kind != "op":
            raise GuardError(
                f"unexpected {_describe(op)} at column {op.col}; expected {_OP_TEXT} after '{tok.text}'",
                op.col,
            )
        self.advance()
        num = self.peek()
        if num.kind != "num":
            raise GuardError(
                f"expected a number after '{op.text}' at column {num.col}, found {_describe(num)}",
                num.col,
            )
        value = float(num.text)
        if not math.isfinite(value):
            raise GuardError(f"number '{num.text}' at column {num.col} is not finite", num.col)
        self.advance()
        return Compare(tok.text, op.text, value)


def parse(text: str, variables: Collection[str], long_bool: bool = False) -> Expr:
    """Parse guard ``text`` over the allowed ``variables``; raises GuardError."""
    if len(text) > MAX_LENGTH:
        raise GuardError(
            f"guard is {len(text)} characters long, over the limit of {MAX_LENGTH} "
            f"at column {MAX_LENGTH + 1}",
            MAX_LENGTH + 1,
        )
    return _Parser(_tokenize(text), variables, long_bool).guard()


def _number(value: float) -> str:
    return repr(float(value))


def to_text(expr: Expr) -> str:
    """Canonical text for ``expr``; ``parse(to_text(e)) == e``."""
    if isinstance(expr, Compare):
        return f"{expr.var} {expr.op} {_number(expr.value)}"
    if isinstance(expr, Not):
        return f"not ({to_text(expr.operand)})"
    # and/or: a Compare or Not never needs parentheses; a left child of the same kind chains.
    kind = type(expr)

    def side(child: Expr, is_left: bool) -> str:
        text = to_text(child)
        if isinstance(child, (Compare, Not)) or (is_left and isinstance(child, kind)):
            return text
        return f"({text})"

    word = "and" if isinstance(expr, And) else "or"
    return f"{side(expr.left, True)} {word} {side(expr.right, False)}"


def _compile_compare(i: int, op: str, c: float) -> Callable[[Sequence[float]], bool]:
    if op == "<":
        return lambda x: x[i] < c
    if op == "<=":
        return lambda x: x[i] <= c
    if op == ">":
        return lambda x: x[i] > c
    if op == ">=":
        return lambda x: x[i] >= c
    raise GenomeError(f"unknown comparison operator '{op}'; use {_OP_TEXT}")


def compile_guard(expr: Expr, index: Mapping[str, int]) -> Callable[[Sequence[float]], bool]:
    """A closure over a list of variable values (``x[index[var]]``) that evaluates ``expr``."""
    if isinstance(expr, Compare):
        if expr.var not in index:
            raise GenomeError(
                f"guard uses variable '{expr.var}' that is not provided; "
                f"known: {', '.join(sorted(index))}" + closest(expr.var, list(index))
            )
        return _compile_compare(index[expr.var], expr.op, float(expr.value))
    if isinstance(expr, Not):
        inner = compile_guard(expr.operand, index)
        return lambda x: not inner(x)
    left = compile_guard(expr.left, index)
    right = compile_guard(expr.right, index)
    if isinstance(expr, And):
        return lambda x: left(x) and right(x)
    return lambda x: left(x) or right(x)


GUARD_OPS = ("<", "<=", ">", ">=", "not", "and", "or")  # instruction codes of guard_program: their index


def guard_program(expr: Expr, index: Mapping[str, int]) -> list[tuple[int, int, float]]:
    """``expr`` as a postfix program of (op, variable index, constant) for the compiled control cycle
    (dse_cli/episodes/cycle.py guard): comparisons push, not/and/or pop. Same checks as compile_guard."""
    if isinstance(expr, Compare):
        compile_guard(expr, index)  # the same error for an unknown variable or operator
        return [(GUARD_OPS.index(expr.op), index[expr.var], float(expr.value))]
    if isinstance(expr, Not):
        return guard_program(expr.operand, index) + [(GUARD_OPS.index("not"), 0, 0.0)]
    word = "and" if isinstance(expr, And) else "or"
    return guard_program(expr.left, index) + guard_program(expr.right, index) + [(GUARD_OPS.index(word), 0, 0.0)]


def comparisons(expr: Expr) -> list[Compare]:
    """The comparisons in ``expr``, left to right."""
    if isinstance(expr, Compare):
        return [expr]
    if isinstance(expr, Not):
        return comparisons(expr.operand)
    return comparisons(expr.left) + comparisons(expr.right)


def variables_of(expr: Expr) -> set[str]:
    """The variable names used in ``expr``."""
    return {c.var for c in comparisons(expr)}


def replace_comparison(expr: Expr, k: int, new: Compare) -> Expr:
    """``expr`` with its ``k``-th comparison (in ``comparisons`` order) replaced by ``new``."""
    count = len(comparisons(expr))
    if not 0 <= k < count:
        raise IndexError(f"comparison {k} out of range; the guard has {count}")

    def walk(e: Expr, k: int) -> Expr:
        if isinstance(e, Compare):
            return new
        if isinstance(e, Not):
            return Not(walk(e.operand, k))
        n_left = len(comparisons(e.left))
        if k < n_left:
            return type(e)(walk(e.left, k), e.right)
        return type(e)(e.left, walk(e.right, k - n_left))

    return walk(expr, k)
