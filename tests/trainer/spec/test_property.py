"""Property tests: no input raises anything but SpecError (and none hangs)."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trainer.spec import (
    ERROR_CODES,
    FUNCTIONS,
    SpecError,
    ast,
    compile_expression,
    parse_expression,
    to_source,
)

from .conftest import FETCH, HANG_GUARD, PLANAR, batch

TOKENS = [
    *[
        "pos",
        "prev",
        "grip",
        "block",
        "block_rel",
        "grip_vel",
        "x",
        "y",
        "z",
        "w",
        "a",
        "_",
        "__class__",
    ],
    *["nan", "inf", "NaN", "True", "None", "lambda", "import", "for", "in", "if"],
    *["0", "1", "2.5", ".5", "1e3", "1e999", "9" * 40, "-1", "007", "1.", "1e", "0x10"],
    *["+", "-", "*", "/", "**", "<", "<=", ">", ">=", "==", "!=", "and", "or", "not"],
    *["(", ")", "[", "]", ",", ".", "true", "false"],
    *list(FUNCTIONS),
    *["open", "eval", "getattr", "exec"],
    *[
        "'",
        '"',
        ":",
        ";",
        "=",
        "{",
        "}",
        "@",
        "%",
        "\x00",
        "\u043e",
        "\uff11",
        "\n",
        "\t",
        "#",
        "\\",
    ],
]

token_soup = st.lists(st.sampled_from(TOKENS), max_size=60)
spaced = token_soup.map(" ".join)
glued = token_soup.map("".join)

LEAVES = [
    "pos", "prev.pos", "pos.x", "pos.y", "prev.pos.y", "pos[-1]", "pos[0]", "pos.z", "pos[2]",
    "grip", "prev.block", "block.x", "grip_vel[-1]", "block_rel.z", "nope", "prev.nope",
    "[1, 2]", "[pos.x, 3]", "[1, 2, 3]", "true", "false",
]  # fmt: skip


def _grow(children: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
    return st.one_of(
        st.tuples(children, st.sampled_from(ast.BINARY_OPS), children).map(
            lambda t: f"({t[0]} {t[1]} {t[2]})"
        ),
        st.tuples(st.sampled_from(["-", "not ", "+", "- -"]), children).map(lambda t: t[0] + t[1]),
        st.tuples(st.sampled_from([*FUNCTIONS, "foo", "open"]), st.lists(children, max_size=4)).map(
            lambda t: f"{t[0]}({', '.join(t[1])})"
        ),
        st.lists(children, min_size=1, max_size=3).map(lambda xs: "[" + ", ".join(xs) + "]"),
        st.tuples(children, st.sampled_from([".x", ".y", ".z", "[0]", "[-1]", "[5]", ".q"])).map(
            lambda t: f"({t[0]}){t[1]}"
        ),
    )


numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
)
expressions = st.recursive(st.one_of(st.sampled_from(LEAVES), numbers), _grow, max_leaves=40)
sources = st.one_of(spaced, glued, st.text(max_size=120), expressions, expressions)

_S32, _N32 = batch(PLANAR, 8, dtype=torch.float32)
_FS32, _FN32 = batch(FETCH, 8, dtype=torch.float32)


def _exercise(src: str, fetch: bool) -> None:
    schema = FETCH if fetch else PLANAR
    try:
        reward = compile_expression(src, schema)
    except SpecError as err:
        assert err.code in ERROR_CODES
        assert isinstance(err.message, str) and err.message
        if err.span is not None:
            assert 0 <= err.span[0] <= err.span[1] <= len(src)
        return
    s, n = (_FS32, _FN32) if fetch else (_S32, _N32)
    out = reward(s, n)
    assert out.shape == (8,) and out.dtype == torch.float32
    assert parse_expression(to_source(reward.ast)) == reward.ast


@HANG_GUARD
def test_only_spec_errors() -> None:
    seen: list[str] = []

    @settings(
        max_examples=2000,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(src=sources, fetch=st.booleans())
    def run(src: str, fetch: bool) -> None:
        _exercise(src, fetch)
        seen.append(src)

    compile_expression("pos.x", PLANAR)  # warm the parser
    run()
    assert len(seen) >= 2000


@settings(max_examples=300, deadline=None, database=None)
@given(src=expressions)
def test_printer_round_trips(src: str) -> None:
    try:
        tree = parse_expression(src)
    except SpecError:
        return
    text = to_source(tree)
    again = parse_expression(text)
    assert again == tree
    assert to_source(again) == text


# --- differential test: well-typed random expressions vs an independent numpy evaluator ---

SCALAR_LEAVES = ["pos.x", "pos.y", "prev.pos.x", "prev.pos[-1]", "pos[0]", "true", "false"]
VECTOR_LEAVES = ["pos", "prev.pos", "[pos.y, 1]", "[0.5, -2]"]
small = st.floats(-4, 4, allow_nan=False).map(lambda v: repr(round(v, 3)))


def _typed(depth: int) -> st.SearchStrategy[tuple[str, int]]:
    """(source, dim) pairs that always type-check: dim 0 = scalar, else a vector(2)."""
    base = st.one_of(
        st.tuples(st.one_of(st.sampled_from(SCALAR_LEAVES), small), st.just(0)),
        st.tuples(st.sampled_from(VECTOR_LEAVES), st.just(2)),
    )
    if depth == 0:
        return base
    sub = _typed(depth - 1)

    def binop(t):
        (a, da), op, (b, db) = t
        return f"({a} {op} {b})", max(da, db)

    def func(t):
        name, args = t
        dims = [d for _, d in args]
        srcs = [s for s, _ in args]
        joined = ", ".join(srcs)
        if name in ("dist", "dist1", "dot"):
            return f"{name}({joined})", 0
        if name == "within":
            return f"within({srcs[0]}, {srcs[1]}, abs({srcs[2]}))", 0
        if name in ("norm", "sum"):
            return f"{name}({srcs[0]})", 0
        if name in ("abs", "exp", "log", "sqrt"):
            return f"{name}({srcs[0]})", dims[0]
        return f"{name}({joined})", max(dims)

    arity = {"dist": 2, "dist1": 2, "dot": 2, "within": 3, "norm": 1, "sum": 1, "abs": 1,
             "exp": 1, "log": 1, "sqrt": 1, "clip": 3, "where": 3}  # fmt: skip
    scalar_sub = sub.filter(lambda t: t[1] == 0)
    calls = st.one_of(
        *[
            st.tuples(
                st.just(name),
                st.tuples(
                    *[scalar_sub if (name == "within" and i == 2) else sub for i in range(n)]
                ),
            ).map(func)
            for name, n in arity.items()
        ],
        st.tuples(
            st.sampled_from(["min", "max"]), st.lists(sub, min_size=2, max_size=3).map(tuple)
        ).map(func),
    )
    return st.one_of(
        base,
        st.tuples(sub, st.sampled_from(ast.BINARY_OPS), sub).map(binop),
        st.tuples(st.sampled_from(["-", "not "]), sub).map(
            lambda t: (f"({t[0]}{t[1][0]})", t[1][1])
        ),
        st.tuples(sub.filter(lambda t: t[1] == 2), st.sampled_from([".x", ".y", "[-1]"])).map(
            lambda t: (f"({t[0][0]}){t[1]}", 0)
        ),
        st.tuples(scalar_sub, scalar_sub).map(lambda t: (f"[{t[0][0]}, {t[1][0]}]", 2)),
        calls,
    )


def _scalar_reward(t: tuple[str, int]) -> str:
    src, dim = t
    return src if dim == 0 else f"sum({src})"


typed_rewards = _typed(3).map(_scalar_reward)


def _np_eval(node: ast.Node, s: np.ndarray, n: np.ndarray, schema) -> np.ndarray:
    """Independent reference: numpy, float64, (B,) for scalars and (B, d) for vectors."""
    ev = lambda x: _np_eval(x, s, n, schema)  # noqa: E731
    b = n.shape[0]
    if isinstance(node, ast.Number):
        return np.full(b, node.value)
    if isinstance(node, ast.Feature):
        sl = schema.slice(node.name)
        return (s if node.prev else n)[:, sl]
    if isinstance(node, ast.Vector):
        return np.stack([np.broadcast_to(ev(i), (b,)) for i in node.items], axis=1)
    if isinstance(node, ast.Component):
        return ev(node.operand)[:, node.index]
    if isinstance(node, ast.Unary):
        x = ev(node.operand)
        return -x if node.op == "-" else (x == 0).astype(float)
    if isinstance(node, ast.Binary):
        x, y = _bcast(ev(node.left), ev(node.right))
        ops = {
            "+": np.add, "-": np.subtract, "*": np.multiply, "/": np.divide, "**": np.power,
            "<": np.less, "<=": np.less_equal, ">": np.greater, ">=": np.greater_equal,
            "==": np.equal, "!=": np.not_equal, "and": np.logical_and, "or": np.logical_or,
        }  # fmt: skip
        return ops[node.op](x, y).astype(float)
    assert isinstance(node, ast.Call)
    args = [ev(a) for a in node.args]
    f = node.func

    def red(v: np.ndarray, g) -> np.ndarray:
        return g(v) if v.ndim == 1 else np.stack([g(v[:, i]) for i in range(v.shape[1])]).T

    if f in ("dist", "dist1", "dot", "within"):
        x, y = _bcast(args[0], args[1])
        if f == "dot":
            return x * y if x.ndim == 1 else _seqsum(x * y)
        d = x - y
        dist = (
            np.abs(d)
            if d.ndim == 1
            else (np.sqrt(_seqsum(d * d)) if f != "dist1" else _seqsum(np.abs(d)))
        )
        return (dist <= args[2]).astype(float) if f == "within" else dist
    if f == "norm":
        v = args[0]
        return np.abs(v) if v.ndim == 1 else np.sqrt(_seqsum(v * v))
    if f == "sum":
        return args[0] if args[0].ndim == 1 else _seqsum(args[0])
    if f in ("abs", "exp", "log", "sqrt"):
        return {"abs": np.abs, "exp": np.exp, "log": np.log, "sqrt": np.sqrt}[f](args[0])
    if f in ("min", "max"):
        out = args[0]
        for a in args[1:]:
            out, a = _bcast(out, a)
            out = np.minimum(out, a) if f == "min" else np.maximum(out, a)
        return out
    if f == "clip":
        x, lo = _bcast(args[0], args[1])
        x, hi = _bcast(np.maximum(x, lo), args[2])
        return np.minimum(x, hi)
    assert f == "where"
    c, x = _bcast(args[0], args[1])
    c, y = _bcast(c, args[2])
    x, y = _bcast(x, y)
    c, x = _bcast(c, x)
    return np.where(c != 0, x, y)


def _bcast(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if x.ndim == y.ndim:
        return x, y
    if x.ndim == 1:
        return np.broadcast_to(x[:, None], y.shape), y
    return x, np.broadcast_to(y[:, None], x.shape)


def _seqsum(v: np.ndarray) -> np.ndarray:
    out = v[:, 0].copy()
    for i in range(1, v.shape[1]):
        out = out + v[:, i]
    return out


_GEN = np.random.default_rng(0)
_S64 = np.concatenate([_GEN.uniform(-3, 3, (12, 2)), _GEN.integers(-2, 3, (4, 2)).astype(float)])
_N64 = np.concatenate([_GEN.uniform(-3, 3, (12, 2)), _GEN.integers(-2, 3, (4, 2)).astype(float)])


@settings(
    max_examples=600, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow]
)
@given(src=typed_rewards)
def test_random_well_typed_expressions_match_numpy(src: str) -> None:
    try:
        reward = compile_expression(src, PLANAR)
    except SpecError as err:
        # Only a size limit, or a constant sub-expression that is not finite, may stop a
        # well-typed expression.
        assert err.code == "limit" or (
            err.code == "number" and "not a finite number" in err.message
        ), err
        return
    got = reward(torch.from_numpy(_S64), torch.from_numpy(_N64)).numpy()
    with np.errstate(all="ignore"):
        want = _np_eval(reward.ast, _S64, _N64, PLANAR)
    assert got.shape == want.shape == (16,)
    same = (got == want) | (np.isnan(got) & np.isnan(want))
    close = np.isclose(got, want, rtol=1e-6, atol=1e-9)
    bad = ~(same | close)
    assert not bad.any(), (src, got[bad], want[bad])
