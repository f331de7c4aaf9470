"""Compiled expressions agree with hand-written torch code, on both schemas."""

from __future__ import annotations

import zlib
from collections.abc import Callable

import pytest
import torch
from torch import Tensor

from trainer.spec import FUNCTIONS, compile_expression, parse_expression
from trainer.spec.ast import BINARY_OPS, UNARY_OPS, Binary, Call, Unary, walk

from .conftest import FETCH, HANG_GUARD, PLANAR, batch

Ref = Callable[[Tensor, Tensor], Tensor]


def _norm(v: Tensor) -> Tensor:
    return torch.linalg.vector_norm(v, dim=-1)


def _b(x: Tensor) -> Tensor:
    return x.to(torch.get_default_dtype()) if x.dtype == torch.bool else x


def t(values: list[float], like: Tensor) -> Tensor:
    return torch.tensor(values, dtype=like.dtype)


PLANAR_CASES: list[tuple[str, Ref]] = [
    ("-dist(pos, [50, -30])", lambda s, n: -_norm(n - t([50, -30], n))),
    ("dist1(pos, prev.pos)", lambda s, n: (n - s).abs().sum(-1)),
    ("norm(pos - prev.pos)", lambda s, n: _norm(n - s)),
    ("abs(pos.x) + sqrt(abs(pos.y))", lambda s, n: n[:, 0].abs() + n[:, 1].abs().sqrt()),
    ("exp(-norm(pos) / 100)", lambda s, n: torch.exp(-_norm(n) / 100)),
    ("log(1 + pos.x ** 2)", lambda s, n: torch.log(1 + n[:, 0] ** 2)),
    ("min(pos.x, pos.y, 3)", lambda s, n: n[:, 0].minimum(n[:, 1]).clamp(max=3)),
    ("max(pos, prev.pos).y", lambda s, n: torch.maximum(n, s)[:, 1]),
    ("sum(clip(pos, -10, [5, 20]))", lambda s, n: n[:, 0].clamp(-10, 5) + n[:, 1].clamp(-10, 20)),
    ("dot(pos, prev.pos)", lambda s, n: (n * s).sum(-1)),
    ("where(pos.x > prev.pos.x, 1, -1)", lambda s, n: torch.where(n[:, 0] > s[:, 0], 1.0, -1.0)),
    ("within(pos, [1, 2], 50)", lambda s, n: (_norm(n - t([1, 2], n)) <= 50).to(n.dtype)),
    (
        "pos.x * pos.y - pos.x / (1 + abs(pos.y))",
        lambda s, n: n[:, 0] * n[:, 1] - n[:, 0] / (1 + n[:, 1].abs()),
    ),
    ("pos[-1] ** 2 + (+pos[0])", lambda s, n: n[:, 1] ** 2 + n[:, 0]),
    (
        "(pos.x < 0) + (pos.x <= 0) * 2 + (pos.y > 0) * 4 + (pos.y >= 0) * 8"
        " + (pos.x == prev.pos.x) * 16 + (pos.x != 0) * 32",
        lambda s, n: (
            (n[:, 0] < 0).to(n.dtype)
            + (n[:, 0] <= 0).to(n.dtype) * 2
            + (n[:, 1] > 0).to(n.dtype) * 4
            + (n[:, 1] >= 0).to(n.dtype) * 8
            + (n[:, 0] == s[:, 0]).to(n.dtype) * 16
            + (n[:, 0] != 0).to(n.dtype) * 32
        ),
    ),
    (
        "pos.x > 0 and pos.y > 0 or not pos.x > 1",
        lambda s, n: (((n[:, 0] > 0) & (n[:, 1] > 0)) | ~(n[:, 0] > 1)).to(n.dtype),
    ),
    ("-2 * 3 ** 2 - -pos.x", lambda s, n: -18 + n[:, 0]),
    ("sum([pos.x, prev.pos.y, 1e-2])", lambda s, n: n[:, 0] + s[:, 1] + 0.01),
    ("true + false * pos.x + 2 ** -1 * pos.y", lambda s, n: 1 + 0 * n[:, 0] + 0.5 * n[:, 1]),
    ("sum(where([1, 0] > 0, pos, prev.pos))", lambda s, n: n[:, 0] + s[:, 1]),
    ("sum(abs(pos) ** 0.5)", lambda s, n: (n.abs() ** 0.5).sum(-1)),
    ("norm(3 * pos - [1, 2] / 2)", lambda s, n: _norm(3 * n - t([0.5, 1.0], n))),
    ("sum(-pos) + sum(not pos) * 1000", lambda s, n: (-n).sum(-1) + (n == 0).sum(-1) * 1000.0),
    (
        "exp(pos / 100).y + log(abs(pos) + 1).x",
        lambda s, n: (n[:, 1] / 100).exp() + (n[:, 0].abs() + 1).log(),
    ),
    (
        "(pos.x and prev.pos.x) + (pos.y or 0) * 2",
        lambda s, n: ((n[:, 0] != 0) & (s[:, 0] != 0)).to(n.dtype) + (n[:, 1] != 0).to(n.dtype) * 2,
    ),
    (
        "dist(pos.x, prev.pos.x) + dist1(pos.y, 1) + dot(2, pos.x)",
        lambda s, n: (n[:, 0] - s[:, 0]).abs() + (n[:, 1] - 1).abs() + 2 * n[:, 0],
    ),
    ("dist(pos, 0) - norm(pos) + dot(pos, 1) - sum(pos)", lambda s, n: torch.zeros_like(n[:, 0])),
    ("within(pos.x, prev.pos.x, 1)", lambda s, n: ((n[:, 0] - s[:, 0]).abs() <= 1).to(n.dtype)),
    ("[pos.y, pos.x, 7][-1] + [pos.y, pos.x].y", lambda s, n: 7 + n[:, 0]),
    (
        "clip(pos.x, -1, 1) + max(pos.y, 0) - min(pos.y, 0)",
        lambda s, n: n[:, 0].clamp(-1, 1) + n[:, 1].abs(),
    ),
]

TARGET = [1.3, 0.75, 0.42]
G, GV, BL, BR = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)

FETCH_CASES: list[tuple[str, Ref]] = [
    ("-dist(block, [1.3, 0.75, 0.42])", lambda s, n: -_norm(n[:, BL] - t(TARGET, n))),
    (
        "-dist(grip, block) + within(block, [1.3, 0.75, 0.42], 0.05)",
        lambda s, n: (
            -_norm(n[:, G] - n[:, BL]) + (_norm(n[:, BL] - t(TARGET, n)) <= 0.05).to(n.dtype)
        ),
    ),
    ("norm(grip_vel) < 0.1", lambda s, n: (_norm(n[:, GV]) < 0.1).to(n.dtype)),
    (
        "dot(block_rel, grip_vel) / (norm(block_rel) + 1e-6)",
        lambda s, n: (n[:, BR] * n[:, GV]).sum(-1) / (_norm(n[:, BR]) + 1e-6),
    ),
    ("block.z - prev.block.z", lambda s, n: n[:, 8] - s[:, 8]),
    (
        "dist1(block, prev.block) + sum(block_rel * block_rel)",
        lambda s, n: (n[:, BL] - s[:, BL]).abs().sum(-1) + (n[:, BR] ** 2).sum(-1),
    ),
    (
        "where(norm(block_rel) < 100, -dist(block, [1.3, 0.75, 0.42]), -norm(block_rel))",
        lambda s, n: torch.where(
            _norm(n[:, BR]) < 100, -_norm(n[:, BL] - t(TARGET, n)), -_norm(n[:, BR])
        ),
    ),
    (
        "max(grip.x, block.x) - min(grip.y, block.y)",
        lambda s, n: torch.maximum(n[:, 0], n[:, 6]) - torch.minimum(n[:, 1], n[:, 7]),
    ),
    ("clip(block_rel, -0.1, 0.1).z", lambda s, n: n[:, 11].clamp(-0.1, 0.1)),
    (
        "sum(exp(-abs(grip - block) / 50))",
        lambda s, n: (-(n[:, G] - n[:, BL]).abs() / 50).exp().sum(-1),
    ),
    ("sqrt(grip.x ** 2 + grip.y ** 2)", lambda s, n: torch.hypot(n[:, 0], n[:, 1])),
    (
        "-dist(grip, prev.grip) * (grip_vel[-1] >= 0)",
        lambda s, n: -_norm(n[:, G] - s[:, G]) * (n[:, 5] >= 0).to(n.dtype),
    ),
]


def _check(src: str, ref: Ref, schema, dtype: torch.dtype = torch.float64) -> None:
    s, n = batch(schema, 64, seed=zlib.crc32(src.encode()) % 1000, dtype=dtype)
    reward = compile_expression(src, schema)
    got = reward(s, n)
    want = _b(ref(s, n)).to(dtype)
    assert got.shape == (64,) and got.dtype == dtype
    tol = {"rtol": 1e-9, "atol": 1e-9} if dtype == torch.float64 else {"rtol": 1e-4, "atol": 1e-4}
    torch.testing.assert_close(got, want, equal_nan=True, **tol)


@pytest.mark.parametrize(("src", "ref"), PLANAR_CASES, ids=[c[0] for c in PLANAR_CASES])
def test_planar_agrees_with_torch(src: str, ref: Ref) -> None:
    _check(src, ref, PLANAR)
    _check(src, ref, PLANAR, torch.float32)


@pytest.mark.parametrize(("src", "ref"), FETCH_CASES, ids=[c[0] for c in FETCH_CASES])
def test_fetch_agrees_with_torch(src: str, ref: Ref) -> None:
    _check(src, ref, FETCH)
    _check(src, ref, FETCH, torch.float32)


def test_cases_cover_every_function_and_operator() -> None:
    funcs: set[str] = set()
    binops: set[str] = set()
    unops: set[str] = set()
    for src, _ in PLANAR_CASES + FETCH_CASES:
        for node in walk(parse_expression(src)):
            if isinstance(node, Call):
                funcs.add(node.func)
            elif isinstance(node, Binary):
                binops.add(node.op)
            elif isinstance(node, Unary):
                unops.add(node.op)
    assert funcs == set(FUNCTIONS)
    assert binops == set(BINARY_OPS)
    assert unops == set(UNARY_OPS)
    assert len({src for src, _ in PLANAR_CASES + FETCH_CASES}) >= 20


def test_uses_prev_and_metadata() -> None:
    r = compile_expression("-dist(pos, [50, -30])", PLANAR)
    assert r.uses_prev is False
    assert r.source == "-dist(pos, [50, -30])"
    assert r.ast == parse_expression("-dist(pos,[50,-30])")
    assert r.schema == {"pos": 2}
    assert len(r.spec_hash) == 64
    assert r.spec_hash == compile_expression("-dist(pos, [50, -30])", {"pos": 2}).spec_hash
    assert compile_expression("pos.x - prev.pos.x", PLANAR).uses_prev is True


def test_constant_expression_broadcasts() -> None:
    s, n = batch(PLANAR, 10)
    out = compile_expression("1 + 2 * 3", PLANAR)(s, n)
    assert out.shape == (10,) and torch.all(out == 7)
    out[0] = 0.0  # the result is a fresh tensor, not a cached constant
    assert torch.all(compile_expression("1 + 2 * 3", PLANAR)(s, n) == 7)


def test_result_never_aliases_the_input() -> None:
    s, n = batch(PLANAR, 8)
    for src in ("pos.x", "+prev.pos.y", "sum(pos.x)", "[pos.x, 1].x"):
        out = compile_expression(src, PLANAR)(s, n)
        out.add_(1000)
        assert n.abs().max() <= 128 and s.abs().max() <= 128, src


def test_dtypes_and_conversion() -> None:
    r = compile_expression("-dist(pos, [0.5, 1]) + (pos.x > 0)", PLANAR)
    for dtype in (torch.float16, torch.bfloat16, torch.float32, torch.float64):
        s, n = batch(PLANAR, 16, dtype=dtype)
        assert r(s, n).dtype == dtype
    s, n = batch(PLANAR, 16)
    ints = r(s.round().to(torch.int64), n.round().to(torch.int64))
    assert ints.dtype == torch.get_default_dtype()
    mixed = r(s.float(), n)
    assert mixed.dtype == torch.float64


def test_leading_batch_dims_and_single_state() -> None:
    r = compile_expression("pos.x - prev.pos.y + norm(pos)", PLANAR)
    s, n = batch(PLANAR, 24)
    flat = r(s, n)
    assert r(s.reshape(4, 6, 2), n.reshape(4, 6, 2)).shape == (4, 6)
    torch.testing.assert_close(r(s.reshape(4, 6, 2), n.reshape(4, 6, 2)).reshape(-1), flat)
    one = r(s[3], n[3])
    assert one.shape == ()
    torch.testing.assert_close(one, flat[3])
    assert compile_expression("3", PLANAR)(s[0], n[0]).shape == ()


def test_bad_inputs() -> None:
    r = compile_expression("pos.x", PLANAR)
    s, n = batch(PLANAR, 4)
    with pytest.raises(ValueError):
        r(s, n[:2])
    with pytest.raises(ValueError):
        r(torch.zeros(4, 3), torch.zeros(4, 3))
    with pytest.raises(TypeError):
        r([[0.0, 0.0]], [[0.0, 0.0]])  # type: ignore[arg-type]


def test_meta_device_constants_follow_the_input() -> None:
    r = compile_expression("-dist(pos, [50, -30]) + within(pos, [1, 2], 0.5)", PLANAR)
    s = torch.empty(5, 2, device="meta")
    out = r(s, s)
    assert out.device.type == "meta" and out.shape == (5,)


def test_runtime_inf_nan_are_allowed() -> None:
    s, n = batch(PLANAR, 4)
    z = torch.zeros_like(n)
    assert torch.all(compile_expression("log(pos.x)", PLANAR)(s, z) == float("-inf"))
    assert torch.all(torch.isnan(compile_expression("pos.x / pos.y", PLANAR)(s, z)))
    big = torch.full_like(n, 1000.0)
    assert torch.all(compile_expression("exp(pos.x)", PLANAR)(s, big) == float("inf"))


def test_gradients_flow() -> None:
    r = compile_expression(
        "-dist(pos, [50, -30]) + dot(pos, prev.pos) / 100 + sum(clip(pos, -1, 1))"
        " + dist1(pos, prev.pos) + norm(pos) + sqrt(abs(pos.x) + 1)",
        PLANAR,
    )
    s, n = batch(PLANAR, 8)
    s = (s[:4] + 0.3).requires_grad_()
    n = (n[:4] + 0.7).requires_grad_()
    assert torch.autograd.gradcheck(r, (s, n))


def test_inference_mode_then_autograd() -> None:
    r = compile_expression("-dist(pos, [50, -30])", PLANAR)
    s, n = batch(PLANAR, 4)
    with torch.inference_mode():
        r(s, n)  # fills the constant cache inside inference mode
    n = n.clone().requires_grad_()
    r(s, n).sum().backward()
    assert n.grad is not None


@HANG_GUARD
def test_large_batch_is_one_vectorised_call() -> None:
    r = compile_expression("-dist(pos, [50, -30])", PLANAR)
    s, n = batch(PLANAR, 200_000, dtype=torch.float32)
    out = r(s, n)
    assert out.shape == (200_000,)


def test_pickle_recompiles() -> None:
    import pickle

    r = compile_expression("-dist(pos, [50, -30]) + 0.1 * prev.pos.x", PLANAR)
    again = pickle.loads(pickle.dumps(r))
    s, n = batch(PLANAR, 16)
    torch.testing.assert_close(again(s, n), r(s, n))
    assert (again.source, again.ast, again.schema, again.uses_prev, again.spec_hash) == (
        r.source,
        r.ast,
        r.schema,
        r.uses_prev,
        r.spec_hash,
    )


def test_parsing_and_evaluation_are_thread_safe() -> None:
    from concurrent.futures import ThreadPoolExecutor

    exprs = [src for src, _ in PLANAR_CASES]
    s, n = batch(PLANAR, 32)
    want = {src: compile_expression(src, PLANAR)(s, n) for src in exprs}
    shared = {src: compile_expression(src, PLANAR) for src in exprs}

    def work(i: int) -> bool:
        src = exprs[i % len(exprs)]
        fresh = compile_expression(src, PLANAR)(s, n)
        reused = shared[src](s.float(), n.float())  # fills the float32 constant caches
        return bool(torch.equal(fresh, want[src])) and reused.shape == (32,)

    with ThreadPoolExecutor(max_workers=8) as pool:
        assert all(pool.map(work, range(200)))
