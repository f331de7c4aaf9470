"""Parsing: precedence, spans, literals, components, the canonical printer."""

from __future__ import annotations

import pytest

from trainer.spec import SpecError, parse_expression, to_source
from trainer.spec.ast import Binary, Call, Component, Feature, Number, Unary, Vector, depth
from trainer.spec.limits import MAX_DEPTH, MAX_NODES, MAX_SOURCE_LENGTH, MAX_TOKENS


def p(src: str):
    return parse_expression(src)


@pytest.mark.parametrize(
    ("src", "canonical"),
    [
        ("a + b * c", "(a + (b * c))"),
        ("a - b - c", "((a - b) - c)"),
        ("a / b / c", "((a / b) / c)"),
        ("a ** b ** c", "(a ** (b ** c))"),
        ("-a ** 2", "(-(a ** 2.0))"),
        ("2 ** -a", "(2.0 ** (-a))"),
        ("-a * b", "((-a) * b)"),
        ("a < b + 1", "(a < (b + 1.0))"),
        ("not a < b", "(not (a < b))"),
        ("not a and b", "((not a) and b)"),
        ("a or b and c", "(a or (b and c))"),
        ("a and b or c", "((a and b) or c)"),
        ("(a + b) * c", "((a + b) * c)"),
        ("+a", "a"),
        ("- -a", "(-(-a))"),
        ("a.x.y", "a[0][1]"),
        ("prev.a[-1] * 2", "(prev.a[-1] * 2.0)"),
        ("f(a, b + 1)[0]", "f(a, (b + 1.0))[0]"),
        ("[1, a, -2]", "[1.0, a, (-2.0)]"),
        ("a == b", "(a == b)"),
        ("a != b", "(a != b)"),
        ("a >= b", "(a >= b)"),
        ("a <= b", "(a <= b)"),
        ("a > b", "(a > b)"),
    ],
)
def test_precedence(src: str, canonical: str) -> None:
    tree = p(src)
    assert to_source(tree) == canonical
    assert p(canonical) == tree  # the printer round-trips


def test_nodes_and_spans() -> None:
    src = "-dist(pos, [50, -30])"
    tree = p(src)
    assert tree == Unary("-", Call("dist", (Feature("pos"), Vector((Number(50.0), Number(-30.0))))))
    assert tree.span == (0, len(src))
    call = tree.operand
    assert isinstance(call, Call) and call.span == (1, len(src))
    feat, vec = call.args
    assert feat.span == (6, 9)
    assert vec.span == (11, 20)
    assert vec.items[1].span == (16, 19)  # the folded literal covers its sign


def test_spans_of_postfix_and_prev() -> None:
    src = "prev.pos.x + pos[1]"
    tree = p(src)
    assert isinstance(tree, Binary)
    assert tree.left == Component(Feature("pos", prev=True), 0)
    assert tree.left.span == (0, 10)
    assert tree.left.operand.span == (0, 8)
    assert tree.right == Component(Feature("pos"), 1)
    assert tree.right.span == (13, 19)


def test_components_equal_indices() -> None:
    for name, i in zip("xyzw", range(4), strict=True):
        assert p(f"v.{name}") == p(f"v[{i}]") == Component(Feature("v"), i)
    assert p("v[-2]") == Component(Feature("v"), -2)
    assert p("v[ - 2 ]") == Component(Feature("v"), -2)


@pytest.mark.parametrize(
    ("src", "value"),
    [
        ("0", 0.0),
        ("42", 42.0),
        ("1.5", 1.5),
        (".5", 0.5),
        ("5.", 5.0),
        ("1e3", 1000.0),
        ("1E-3", 0.001),
        ("2.5e+2", 250.0),
        ("1e-400", 0.0),
        ("true", 1.0),
        ("false", 0.0),
        ("-3", -3.0),
        ("9" * 300, float("9" * 300)),
    ],
)
def test_numbers(src: str, value: float) -> None:
    assert p(src) == Number(value)


def test_whitespace_and_newlines_are_ignored() -> None:
    assert p(" \n\t-dist( pos ,\r\n [1, 2] ) ") == p("-dist(pos,[1,2])")


def test_keywords_need_word_boundaries() -> None:
    assert p("notable + prevx + orb + android") == p("((notable + prevx) + orb) + android")
    assert p("not a") == Unary("not", Feature("a"))


@pytest.mark.parametrize(
    ("src", "span"),
    [
        ("a +", (3, 3)),
        ("(a", (2, 2)),
        ("a b", (2, 3)),
        ("a < b < c", (6, 7)),
        ("prev + 1", (5, 6)),
        ("[]", (1, 2)),
        ("f(a,)", (4, 5)),
        ("(pos)(1)", (5, 6)),
        ("pos[0:1]", (5, 6)),
        ("", (0, 0)),
        ("   ", (0, 3)),
    ],
)
def test_syntax_errors_have_spans(src: str, span: tuple[int, int]) -> None:
    with pytest.raises(SpecError) as info:
        p(src)
    err = info.value
    assert err.code == "syntax"
    assert err.span == span
    assert f"at position {span[0]}" in err.message


def test_syntax_error_messages_are_helpful() -> None:
    def msg(src: str) -> str:
        with pytest.raises(SpecError) as info:
            p(src)
        return info.value.message

    assert "do not chain" in msg("0 < a < 1")
    assert "prev.pos" in msg("prev * 2")
    assert "'=='" in msg("a = 1")
    assert "Python" in msg("a if b else c")
    assert "expected an expression" in msg("a *")
    assert "CYRILLIC" in msg("p\u043es")


@pytest.mark.parametrize(
    ("src", "code"),
    [
        ("pos[1.0]", "index"),
        ("pos[x]", "index"),
        ("pos[true]", "index"),
        ("pos[" + "9" * 20 + "]", "index"),
        ("pos.q", "unknown_name"),
        ("pos.__class__", "unknown_name"),
        ("1e999", "number"),
        ("-1e999", "number"),
        ("nan", "number"),
        ("NaN", "number"),
        ("inf", "number"),
        ("-Infinity", "number"),
    ],
)
def test_literal_and_postfix_errors(src: str, code: str) -> None:
    with pytest.raises(SpecError) as info:
        p(src)
    assert info.value.code == code
    assert info.value.span is not None


def test_limits() -> None:
    def code(src: str) -> str:
        with pytest.raises(SpecError) as info:
            p(src)
        return info.value.code

    assert code("x" * (MAX_SOURCE_LENGTH + 1)) == "limit"
    assert len("a" + "+a" * 40) < MAX_SOURCE_LENGTH
    assert code("+".join(["a"] * (MAX_DEPTH + 2))) == "limit"  # a left-deep sum is deep
    assert code("(" * (MAX_DEPTH + 1) + "a" + ")" * (MAX_DEPTH + 1)) == "limit"
    assert code("-" * (MAX_DEPTH + 1) + "a") == "limit"
    assert code("[" + ",".join(["1"] * (MAX_NODES + 1)) + "]") == "limit"
    assert code("(" + "((a))+" * (MAX_TOKENS // 6 + 1) + "a)") == "limit"


def test_within_limits_is_fine() -> None:
    src = "(" * (MAX_DEPTH - 1) + "a" + ")" * (MAX_DEPTH - 1)
    assert p(src) == Feature("a")
    vec = p("[" + ",".join(["1"] * (MAX_NODES - 1)) + "]")
    assert isinstance(vec, Vector) and len(vec.items) == MAX_NODES - 1
    chain = p("-" * (MAX_DEPTH - 1) + "a")
    assert depth(chain) == MAX_DEPTH
    with pytest.raises(SpecError):
        p("-" * MAX_DEPTH + "a")  # one more level than MAX_DEPTH


def test_exact_source_length_limit() -> None:
    ok = "a" * MAX_SOURCE_LENGTH
    assert p(ok) == Feature(ok)
    with pytest.raises(SpecError) as info:
        p(ok + " ")
    assert info.value.code == "limit"
    assert str(MAX_SOURCE_LENGTH) in info.value.message


def test_non_string_is_a_type_error() -> None:
    with pytest.raises(TypeError):
        parse_expression(b"pos.x")  # type: ignore[arg-type]


def test_spec_error_api() -> None:
    with pytest.raises(SpecError) as info:
        p("a +")
    err = info.value
    assert err.to_dict() == {
        "code": "syntax",
        "message": err.message,
        "span": [3, 3],
        "location": None,
    }
    placed = err.with_location("waypoints[1].reward")
    assert placed.location == "waypoints[1].reward"
    assert placed.message == err.message and placed.span == err.span
    assert str(placed).startswith("waypoints[1].reward: ")
    assert "^" in err.render("a +")
    import pickle

    again = pickle.loads(pickle.dumps(placed))
    assert again.to_dict() == placed.to_dict()
    with pytest.raises(ValueError):
        SpecError("no_such_code", "x")
