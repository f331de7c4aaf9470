"""Type errors: each carries the right code, a span over the culprit and a clear message."""

from __future__ import annotations

import pytest

from trainer.spec import (
    SCALAR,
    SpecError,
    ValueType,
    compile_expression,
    parse_expression,
    typecheck,
)

from .conftest import FETCH, PLANAR


def err(src: str, schema=PLANAR) -> SpecError:
    with pytest.raises(SpecError) as info:
        compile_expression(src, schema)
    return info.value


def span_text(src: str, e: SpecError) -> str:
    assert e.span is not None
    return src[e.span[0] : e.span[1]]


def err_at(src: str, code: str, culprit: str, schema=PLANAR) -> SpecError:
    """The error of src, checked to carry ``code`` and a span over exactly ``culprit``."""
    e = err(src, schema)
    assert e.code == code
    assert span_text(src, e) == culprit
    return e


@pytest.mark.parametrize(
    ("src", "culprit", "suggestion"),
    [
        ("-dist(pso, [1, 2])", "pso", "pos"),
        ("po.x + 1", "po", "pos"),
        ("prev.poss.x", "prev.poss", "pos"),
        ("Pos.x", "Pos", "pos"),
    ],
)
def test_unknown_name_did_you_mean(src: str, culprit: str, suggestion: str) -> None:
    e = err_at(src, "unknown_name", culprit)
    assert f"did you mean '{suggestion}'?" in e.message


def test_unknown_name_fetch() -> None:
    src = "-dist(blok, [1.3, 0.75, 0.42])"
    e = err_at(src, "unknown_name", "blok", FETCH)
    assert "did you mean 'block'?" in e.message
    e = err("norm(grip_velocity)", FETCH)
    assert "did you mean 'grip_vel'?" in e.message
    e = err("zzz.x", FETCH)
    assert "did you mean" not in e.message and "grip, grip_vel, block, block_rel" in e.message


def test_function_used_as_name_and_feature_called() -> None:
    e = err("dist + 1")
    assert e.code == "unknown_name" and "is a function" in e.message
    e = err("pos(1)")
    assert e.code == "unknown_function" and "is a feature" in e.message


@pytest.mark.parametrize(
    ("src", "culprit", "suggestion"),
    [
        ("dits(pos, [1, 2])", "dits(pos, [1, 2])", "dist"),
        ("nrom(pos)", "nrom(pos)", "norm"),
        ("1 + clamp(pos.x, 0, 1)", "clamp(pos.x, 0, 1)", None),
        ("open(pos)", "open(pos)", None),
        ("getattr(pos, 1)", "getattr(pos, 1)", None),
        ("eval(1)", "eval(1)", None),
    ],
)
def test_unknown_function(src: str, culprit: str, suggestion: str | None) -> None:
    e = err_at(src, "unknown_function", culprit)
    if suggestion:
        assert f"did you mean '{suggestion}'?" in e.message


@pytest.mark.parametrize(
    ("src", "culprit"),
    [
        ("pos + [1, 2, 3]", "pos + [1, 2, 3]"),
        ("1 + dist(pos, [1, 2, 3])", "dist(pos, [1, 2, 3])"),
        ("dot(pos, [1, 2, 3])", "dot(pos, [1, 2, 3])"),
        ("max(pos, 1, [1, 2, 3]).x", "max(pos, 1, [1, 2, 3])"),
        ("where(pos.x > 0, pos, [1, 2, 3]).x", "where(pos.x > 0, pos, [1, 2, 3])"),
        ("sum(clip(pos, [0, 0, 0], 1))", "clip(pos, [0, 0, 0], 1)"),
        ("(pos == [1, 2, 3]).x", "pos == [1, 2, 3]"),
    ],
)
def test_dimension_mismatch(src: str, culprit: str) -> None:
    e = err_at(src, "dimension", culprit)
    assert "vector(2)" in e.message and "vector(3)" in e.message


def test_dimension_mismatch_fetch() -> None:
    e = err("dist(grip, [1, 2])", FETCH)
    assert e.code == "dimension"
    e = err("dot(grip, prev.block) + sum(grip_vel - [1, 2, 3, 4])", FETCH)
    assert e.code == "dimension" and "vector(4)" in e.message


@pytest.mark.parametrize(
    ("src", "culprit", "expect"),
    [
        ("dist(pos)", "dist(pos)", "takes 2 arguments"),
        ("dist(pos, pos, pos)", "dist(pos, pos, pos)", "takes 2 arguments"),
        ("norm()", "norm()", "takes 1 argument "),
        ("min(pos.x)", "min(pos.x)", "at least 2"),
        ("max()", "max()", "at least 2"),
        ("clip(pos.x, 1)", "clip(pos.x, 1)", "takes 3 arguments"),
        ("where(1, 2)", "where(1, 2)", "takes 3 arguments"),
        ("within(pos, pos)", "within(pos, pos)", "takes 3 arguments"),
        ("abs(1, 2)", "abs(1, 2)", "takes 1 argument "),
    ],
)
def test_arity(src: str, culprit: str, expect: str) -> None:
    e = err_at(src, "arity", culprit)
    assert expect in e.message


@pytest.mark.parametrize(
    ("src", "culprit"),
    [
        ("pos.z", "pos.z"),
        ("pos.w", "pos.w"),
        ("pos[2]", "pos[2]"),
        ("prev.pos[-3]", "prev.pos[-3]"),
    ],
)
def test_index_out_of_range(src: str, culprit: str) -> None:
    e = err_at(src, "index", culprit)
    assert "vector(2)" in e.message


def test_index_in_range_fetch() -> None:
    compile_expression("grip.z + grip[-3] + block_rel[2]", FETCH)
    e = err("grip.w", FETCH)
    assert e.code == "index"


@pytest.mark.parametrize(
    ("src", "culprit"),
    [
        ("pos", "pos"),
        ("pos + 1", "pos + 1"),
        ("abs(pos)", "abs(pos)"),
        ("pos.x.y", "pos.x.y"),
        ("[pos, 1].x", "pos"),
        ("[[1, 2], [3, 4]][0]", "[1, 2]"),
        ("within(pos, [0, 0], [1, 1])", "[1, 1]"),
        ("dist(pos, 1).x", "dist(pos, 1).x"),
    ],
)
def test_type_errors(src: str, culprit: str) -> None:
    err_at(src, "type", culprit)


def test_scalar_reward_message() -> None:
    e = err("pos - prev.pos")
    assert "a reward must be a scalar" in e.message and "vector(2)" in e.message


def test_types_of_nodes() -> None:
    tree = parse_expression("where(pos > 0, pos, prev.pos * 2)")
    info = typecheck(tree, PLANAR)
    assert info.root == ValueType(2)
    assert str(info.root) == "vector(2)"
    assert info.of(tree.args[0]) == ValueType(2)  # comparisons are elementwise
    scalar = typecheck(parse_expression("dist(pos, 0) + norm(3) + sum(4)"), PLANAR).root
    assert scalar == SCALAR and str(scalar) == "scalar"


def test_prev_is_not_a_feature() -> None:
    e = err("prev.prev.x")
    assert e.code in ("unknown_name", "syntax")
    e = err("prev")
    assert e.code == "syntax" and "prev.pos" in e.message


def test_hand_built_asts_are_checked_too() -> None:
    from trainer.spec import compile_ast
    from trainer.spec.ast import Binary, Component, Feature, Number, Unary

    ok = compile_ast(Binary("+", Component(Feature("pos"), 0), Number(1.0)), PLANAR)
    assert ok.source == "(pos[0] + 1.0)"
    with pytest.raises(SpecError) as info:
        compile_ast(Binary("+", Feature("pos"), Number(float("nan"))), PLANAR)
    assert info.value.code == "number"
    deep = Feature("pos")
    for _ in range(10_000):  # far deeper than Python's recursion limit
        deep = Unary("-", deep)
    with pytest.raises(SpecError) as info:
        compile_ast(deep, PLANAR)
    assert info.value.code == "limit"
    chain = Number(1.0)
    for _ in range(40):
        chain = Binary("+", chain, Number(1.0))
    with pytest.raises(SpecError) as info:
        compile_ast(chain, PLANAR)
    assert info.value.code == "limit" and "deep" in info.value.message
