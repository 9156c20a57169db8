"""The guard-expression language: parsing, canonical text, compiled evaluation, hostile input."""

from __future__ import annotations

import math
import operator
import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dse_cli.errors import GenomeError
from dse_cli.genome.expr import (
    And,
    Compare,
    Expr,
    GuardError,
    Not,
    Or,
    comparisons,
    compile_guard,
    parse,
    replace_comparison,
    to_text,
    variables_of,
)

VARS = ("back", "front", "left", "min", "right", "time_state")
INDEX = {name: i for i, name in enumerate(VARS)}


def values(**kw: float) -> list[float]:
    return [kw.get(name, 0.0) for name in VARS]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("front < 0.35", Compare("front", "<", 0.35)),
        ("front<0.35", Compare("front", "<", 0.35)),
        ("  left\t>=\n-1 ", Compare("left", ">=", -1.0)),
        ("min <= 2e-3", Compare("min", "<=", 0.002)),
        ("right > .5", Compare("right", ">", 0.5)),
        ("time_state > +3.", Compare("time_state", ">", 3.0)),
        ("back < 1E+2", Compare("back", "<", 100.0)),
    ],
)
def test_single_comparisons(text: str, expected: Compare) -> None:
    assert parse(text, VARS) == expected
    assert parse(to_text(expected), VARS) == expected


def test_canonical_text() -> None:
    assert to_text(Compare("front", "<", 0.35)) == "front < 0.35"
    assert to_text(Compare("front", "<", 1)) == "front < 1.0"
    text = "(front < 0.35 and not (left > 1.0)) or min <= 0.2"
    expr = parse(text, VARS, long_bool=True)
    assert expr == Or(
        And(Compare("front", "<", 0.35), Not(Compare("left", ">", 1.0))),
        Compare("min", "<=", 0.2),
    )
    assert to_text(expr) == text


def test_precedence_not_and_or() -> None:
    a, b, c = Compare("front", "<", 1.0), Compare("left", "<", 1.0), Compare("right", "<", 1.0)
    assert parse("front < 1 or left < 1 and right < 1", VARS, True) == Or(a, And(b, c))
    assert parse("front < 1 and left < 1 or right < 1", VARS, True) == Or(And(a, b), c)
    assert parse("not front < 1 and left < 1", VARS, True) == And(Not(a), b)
    assert parse("not (front < 1 and left < 1)", VARS, True) == Not(And(a, b))
    assert parse("front < 1 and (left < 1 or right < 1)", VARS, True) == And(a, Or(b, c))
    assert parse("front < 1 or left < 1 or right < 1", VARS, True) == Or(Or(a, b), c)
    assert parse("not not front < 1", VARS, True) == Not(Not(a))
    # right-nested chains need parentheses to come back equal
    assert parse(to_text(Or(a, Or(b, c))), VARS, True) == Or(a, Or(b, c))
    assert parse(to_text(And(a, And(b, c))), VARS, True) == And(a, And(b, c))


@pytest.mark.parametrize(
    ("text", "kw", "expected"),
    [
        ("front < 0.35", {"front": 0.3}, True),
        ("front < 0.35", {"front": 0.35}, False),
        ("front <= 0.35", {"front": 0.35}, True),
        ("front > 0.35", {"front": 0.35}, False),
        ("front >= 0.35", {"front": 0.35}, True),
        ("front < 1 and left > 2", {"front": 0.0, "left": 3.0}, True),
        ("front < 1 and left > 2", {"front": 0.0, "left": 1.0}, False),
        ("front < 1 or left > 2", {"front": 5.0, "left": 3.0}, True),
        ("front < 1 or left > 2", {"front": 5.0, "left": 1.0}, False),
        ("not front < 1", {"front": 5.0}, True),
        ("not (front < 1 or left > 2)", {"front": 5.0, "left": 1.0}, True),
    ],
)
def test_compile_guard_truth(text: str, kw: dict[str, float], expected: bool) -> None:
    guard = compile_guard(parse(text, VARS, long_bool=True), INDEX)
    assert guard(values(**kw)) is expected


def test_compile_guard_unknown_variable() -> None:
    with pytest.raises(GenomeError, match="'front'"):
        compile_guard(Compare("front", "<", 1.0), {"left": 0})


def test_helpers() -> None:
    expr = parse("(front < 1 and not left > 2) or front >= 3", VARS, long_bool=True)
    assert variables_of(expr) == {"front", "left"}
    assert comparisons(expr) == [
        Compare("front", "<", 1.0),
        Compare("left", ">", 2.0),
        Compare("front", ">=", 3.0),
    ]
    new = Compare("min", "<=", 0.5)
    replaced = replace_comparison(expr, 1, new)
    assert comparisons(replaced) == [Compare("front", "<", 1.0), new, Compare("front", ">=", 3.0)]
    assert to_text(replaced) == "(front < 1.0 and not (min <= 0.5)) or front >= 3.0"
    assert replace_comparison(Compare("front", "<", 1.0), 0, new) == new
    with pytest.raises(IndexError):
        replace_comparison(expr, 3, new)


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
compare_st = st.builds(Compare, st.sampled_from(VARS), st.sampled_from(["<", "<=", ">", ">="]), finite)
expr_st: st.SearchStrategy[Expr] = st.recursive(
    compare_st,
    lambda inner: st.one_of(st.builds(And, inner, inner), st.builds(Or, inner, inner), st.builds(Not, inner)),
    max_leaves=12,
)


OPS = {"<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge}


def evaluate(e: Expr, env: dict[str, float]) -> bool:
    """Reference tree-walking evaluation."""
    if isinstance(e, Compare):
        return bool(OPS[e.op](env[e.var], e.value))
    if isinstance(e, Not):
        return not evaluate(e.operand, env)
    if isinstance(e, And):
        return evaluate(e.left, env) and evaluate(e.right, env)
    return evaluate(e.left, env) or evaluate(e.right, env)


def _depth(e: Expr) -> int:
    if isinstance(e, Compare):
        return 0
    if isinstance(e, Not):
        return 1 + _depth(e.operand)
    return 1 + max(_depth(e.left), _depth(e.right))


@settings(max_examples=200, deadline=None)
@given(expr_st, st.lists(finite, min_size=len(VARS), max_size=len(VARS)))
def test_random_ast_round_trip_and_evaluation(expr: Expr, xs: list[float]) -> None:
    if _depth(expr) > 12:  # parentheses and not add nesting; stay well inside MAX_DEPTH
        return
    text = to_text(expr)
    assert parse(text, VARS, long_bool=True) == expr
    assert to_text(parse(text, VARS, long_bool=True)) == text
    assert compile_guard(expr, INDEX)(xs) == evaluate(expr, dict(zip(VARS, xs, strict=True)))


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=60))
def test_arbitrary_text_only_raises_guard_error(text: str) -> None:
    for long_bool in (False, True):
        try:
            parse(text, VARS, long_bool)
        except GuardError as exc:
            assert 1 <= exc.column <= len(text) + 1
            assert "\n" not in str(exc)


guard_alphabet = st.sampled_from(
    ["front", "left", "and", "or", "not", "(", ")", "<", "<=", ">", ">=", "0.5", "-1", " ", "x"]
)


@settings(max_examples=200, deadline=None)
@given(st.lists(guard_alphabet, max_size=20))
def test_token_soup_only_raises_guard_error(parts: list[str]) -> None:
    text = " ".join(parts)
    try:
        expr = parse(text, VARS, long_bool=True)
    except GuardError:
        return
    assert parse(to_text(expr), VARS, long_bool=True) == expr


HOSTILE = [
    ("__import__('os').system('x')", False, 1, "unknown variable '__import__'"),
    ("front.__class__", False, 6, "'.'"),
    ("lambda: 1", False, 1, "unknown variable 'lambda'"),
    ("front < 0.3; import os", False, 12, "';'"),
    ('front < "a"', False, 9, "'\"'"),
    ("front == 1", False, 7, "'=='"),
    ("front != 1", False, 7, "'!='"),
    ("front = 1", False, 7, "'='"),
    ("front + 1 < 2", False, 7, "'+'"),
    ("front +1 < 2", False, 7, "expected <, <=, > or >= after 'front'"),
    ("f(1) < 2", False, 1, "unknown variable 'f'"),
    ("front(1) < 2", False, 6, "unexpected '('"),
    ("1 < 2", False, 1, "expected a variable"),
    ("front < front", False, 9, "expected a number after '<'"),
    ("front < 1 2", False, 11, "unexpected '2'"),
    ("front <", False, 8, "found end of guard"),
    ("front", False, 6, "end of guard"),
    ("front < 1e999", False, 9, "not finite"),
    ("front < -1e400", False, 9, "not finite"),
    ("front < 0.3 and left > 1", False, 13, "needs enable_long_bool"),
    ("front < 0.3 or left > 1", False, 13, "needs enable_long_bool"),
    ("not front < 0.3", False, 1, "needs enable_long_bool"),
    ("(front < 0.3)", False, 1, "needs enable_long_bool"),
    ("", False, 1, "empty guard"),
    ("   ", False, 1, "empty guard"),
    ("fr\u043ent < 1", False, 3, "U+043E"),  # Cyrillic o
    ("\uff46ront < 1", False, 1, "U+FF46"),  # fullwidth f
    ("front \uff1c 1", False, 7, "U+FF1C"),  # fullwidth <
    ("front < \uff11", False, 9, "U+FF11"),  # fullwidth digit 1
    ("front < \u0661", False, 9, "U+0661"),  # Arabic-Indic digit 1
    ("front\u00a0< 1", False, 6, "U+00A0"),  # no-break space
    ("front\uff1c1", False, 6, "U+FF1C"),  # lookalike glued to a name
    ("front < 0.5\u0661", False, 12, "U+0661"),  # lookalike glued to a number
    ("front < 1 and", True, 14, "end of guard"),
    ("(front < 1", True, 11, "expected ')'"),
    ("front < 1)", True, 10, "unexpected ')'"),
    ("front < 1 and and left < 1", True, 15, "unexpected 'and'"),
    ("front and left < 1", True, 7, "expected <, <=, > or >="),
    ("front < 1 AND left < 1", True, 11, "unexpected 'AND'"),
    ("fornt < 1", False, 1, "known: back, front, left, min, right, time_state (did you mean 'front'?)"),
]


@pytest.mark.parametrize(("text", "long_bool", "column", "fragment"), HOSTILE)
def test_hostile_inputs_rejected(text: str, long_bool: bool, column: int, fragment: str) -> None:
    with pytest.raises(GuardError) as info:
        parse(text, VARS, long_bool)
    assert info.value.column == column
    assert fragment in str(info.value)
    assert f"at column {column}" in str(info.value)
    assert isinstance(info.value, GenomeError)


def test_length_limit() -> None:
    text = "front < 1" + " " * 991
    assert len(text) == 1000 and parse(text, VARS) == Compare("front", "<", 1.0)
    with pytest.raises(GuardError, match="limit of 1000") as info:
        parse(text + " ", VARS)
    assert info.value.column == 1001


def test_nesting_limit() -> None:
    assert parse("(" * 32 + "front < 1" + ")" * 32, VARS, True) == Compare("front", "<", 1.0)
    with pytest.raises(GuardError, match="deeper than 32") as info:
        parse("(" * 40 + "front < 1" + ")" * 40, VARS, True)
    assert info.value.column == 33
    with pytest.raises(GuardError, match="deeper than 32") as info:
        parse("not " * 33 + "front < 1", VARS, True)
    assert info.value.column == 4 * 32 + 1
    with pytest.raises(GuardError, match="deeper than 32"):
        parse("not (" * 17 + "front < 1" + ")" * 17, VARS, True)


def test_unknown_variables_respect_caller_list() -> None:
    assert parse("speed < 1", ["speed"]) == Compare("speed", "<", 1.0)
    with pytest.raises(GuardError, match="unknown variable 'front'"):
        parse("front < 1", ["speed"])


def test_numbers_are_finite_floats() -> None:
    expr = parse("front < 123456789012345678901234567890", VARS)
    assert isinstance(expr, Compare) and math.isfinite(expr.value)
    assert parse(to_text(expr), VARS) == expr


def test_no_eval_exec_or_ast_in_genome_package() -> None:
    package = Path(__file__).resolve().parents[1] / "dse_cli" / "genome"
    sources = sorted(package.glob("*.py"))
    assert sources
    for source in sources:
        text = source.read_text(encoding="utf-8")
        assert "eval(" not in text and "exec(" not in text, source.name
        assert not re.search(r"^\s*(import|from)\s+ast\b", text, re.M), source.name
        assert not re.search(r"(?<![\w.])compile\(", text), source.name
