"""Type-checked AST -> a tree of closures over torch tensors, built once per expression.

Runtime values are laid out so that plain torch broadcasting does the right thing:

* a batch scalar has shape ``(..., 1)``, a batch vector ``(..., d)``;
* a constant scalar is a 0-dim tensor, a constant vector has shape ``(d,)``
  (reductions of constants give shape ``(1,)``, which broadcasts the same way).

Constant sub-expressions (no feature inside) are computed once per (dtype, device)
and cached. Each is also folded once at compile time in float64: one that is not finite
there (``9 ** 9 ** 9``, ``1 / 0``, ``log(0)``) is a ``number`` SpecError with its span.
Runtime values on states may still be ``inf``/``nan`` (``log(pos.x)`` at 0); callers that
need finite rewards check them on their states (trainer.epic.degenerate).
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from trainer.spec.ast import (
    Binary,
    Call,
    Component,
    Feature,
    Node,
    Number,
    Unary,
    Vector,
    depth,
    fold,
    to_source,
    uses_prev,
    walk,
)
from trainer.spec.errors import SpecError
from trainer.spec.limits import MAX_DEPTH, MAX_NODES
from trainer.spec.schema import FeatureSchema, SchemaLike
from trainer.spec.typecheck import TypeInfo, check_reward, shorten

logger = logging.getLogger(__name__)

#: A compiled sub-expression: ``(s, s_next) -> value``.
Fn = Callable[[Tensor, Tensor], Tensor]


def _const_cache(fn: Fn) -> Fn:
    """Evaluate a constant sub-expression once per (dtype, device)."""
    cache: dict[tuple[torch.dtype, torch.device], Tensor] = {}

    def cached(s: Tensor, sn: Tensor) -> Tensor:
        key = (sn.dtype, sn.device)
        value = cache.get(key)
        if value is None:
            # Plain tensors (not inference tensors), never tracked by autograd.
            with torch.inference_mode(False), torch.no_grad():
                value = fn(s, sn)
            cache[key] = value
        return value

    return cached


def _number(value: float) -> Fn:
    def f(s: Tensor, sn: Tensor) -> Tensor:
        return torch.tensor(value, dtype=sn.dtype, device=sn.device)

    return f


def _feature(start: int, stop: int, prev: bool) -> Fn:
    if prev:
        return lambda s, sn: s[..., start:stop]
    return lambda s, sn: sn[..., start:stop]


def _vector(items: list[Fn]) -> Fn:
    def f(s: Tensor, sn: Tensor) -> Tensor:
        parts = [t.reshape(1) if t.dim() == 0 else t for t in (g(s, sn) for g in items)]
        return torch.cat(torch.broadcast_tensors(*parts), dim=-1)

    return f


def _component(operand: Fn, index: int) -> Fn:
    stop = index + 1
    return lambda s, sn: operand(s, sn)[..., index:stop]


def _as_float(op: Callable[[Tensor, Tensor], Tensor]) -> Callable[[Tensor, Tensor], Tensor]:
    """A boolean-valued binary op, as 0/1 in the operands' dtype."""

    def f(a: Tensor, b: Tensor) -> Tensor:
        return op(a, b).to(a.dtype)

    return f


_BINARY: dict[str, Callable[[Tensor, Tensor], Tensor]] = {
    "+": torch.add,
    "-": torch.sub,
    "*": torch.mul,
    "/": torch.div,
    "**": torch.pow,
    "<": _as_float(torch.lt),
    "<=": _as_float(torch.le),
    ">": _as_float(torch.gt),
    ">=": _as_float(torch.ge),
    "==": _as_float(torch.eq),
    "!=": _as_float(torch.ne),
    "and": _as_float(torch.logical_and),
    "or": _as_float(torch.logical_or),
}


def _binary(op: Callable[[Tensor, Tensor], Tensor], a: Fn, b: Fn) -> Fn:
    return lambda s, sn: op(a(s, sn), b(s, sn))


def _unary(op: Callable[[Tensor], Tensor], a: Fn) -> Fn:
    return lambda s, sn: op(a(s, sn))


def _not(x: Tensor) -> Tensor:
    return torch.logical_not(x).to(x.dtype)


#: Vectors up to this many components are reduced column by column: torch's reductions
#: over a tiny innermost dimension are several times slower than a few fused adds.
_COLUMNWISE_MAX_DIM = 16


def _l2(v: Tensor) -> Tensor:
    d = v.shape[-1]
    if d > _COLUMNWISE_MAX_DIM:
        return torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    col = v[..., 0:1]
    out = col * col
    for i in range(1, d):
        col = v[..., i : i + 1]
        out.addcmul_(col, col)
    return out.sqrt_()


def _sum(v: Tensor) -> Tensor:
    d = v.shape[-1]
    if d > _COLUMNWISE_MAX_DIM:
        return v.sum(dim=-1, keepdim=True)
    if d == 1:
        return v
    out = v[..., 0:1] + v[..., 1:2]
    for i in range(2, d):
        out.add_(v[..., i : i + 1])
    return out


def _l1(v: Tensor) -> Tensor:
    return _sum(v.abs())


_ELEMENTWISE: dict[str, Callable[[Tensor], Tensor]] = {
    "abs": torch.abs,
    "exp": torch.exp,
    "log": torch.log,
    "sqrt": torch.sqrt,
}


def _nary(op: Callable[[Tensor, Tensor], Tensor], fns: list[Fn]) -> Fn:
    def f(s: Tensor, sn: Tensor) -> Tensor:
        return functools.reduce(op, (g(s, sn) for g in fns))

    return f


def _call(node: Call, args: list[Fn], vector_args: bool) -> Fn:
    """Closure of a built-in call; ``vector_args``: the (broadcast) arguments are vectors."""
    func = node.func
    if func in ("dist", "dist1", "dot", "within"):
        a, b = args[0], args[1]
        if func == "dot":
            reduce_pair: Callable[[Tensor, Tensor], Tensor] = (
                (lambda x, y: _sum(x * y)) if vector_args else torch.mul
            )
            return _binary(reduce_pair, a, b)
        norm = (_l2 if func != "dist1" else _l1) if vector_args else torch.abs
        diff = _binary(torch.sub, a, b)
        dist = _unary(norm, diff)
        if func == "within":
            return _binary(_as_float(torch.le), dist, args[2])
        return dist
    if func == "norm":
        return _unary(_l2 if vector_args else torch.abs, args[0])
    if func == "sum":
        return _unary(_sum, args[0]) if vector_args else args[0]
    if func in _ELEMENTWISE:
        return _unary(_ELEMENTWISE[func], args[0])
    if func == "min":
        return _nary(torch.minimum, args)
    if func == "max":
        return _nary(torch.maximum, args)
    if func == "clip":
        x, lo, hi = args
        return lambda s, sn: torch.minimum(torch.maximum(x(s, sn), lo(s, sn)), hi(s, sn))
    if func == "where":
        c, a, b = args
        return lambda s, sn: torch.where(c(s, sn) != 0, a(s, sn), b(s, sn))
    raise AssertionError(f"function {func!r} passed the type checker but has no closure")


def _balanced(text: str) -> bool:
    depth = 0
    for ch in text:
        depth += (ch in "([") - (ch in ")]")
        if depth < 0:
            return False
    return depth == 0


def _check_constant(node: Node, fn: Fn, probe: Tensor, source: str | None) -> None:
    """Fold a constant sub-expression in float64; a non-finite value is a spec error at its span.

    Called bottom-up, so the innermost offending sub-expression is the one reported.
    """
    value = fn(probe, probe).flatten()
    finite = torch.isfinite(value)
    if bool(finite.all()):
        return
    bad = float(value[~finite][0])
    text = to_source(node)
    if source is not None and node.span is not None:
        quoted = source[node.span[0] : node.span[1]]
        if _balanced(quoted):  # a span may cut parentheses: "(-8) ** (1/3)" spans "-8) ** (1/3"
            text = quoted
    raise SpecError(
        "number",
        f"the constant '{shorten(text, 60)}' evaluates to {bad}, not a finite number",
        node.span,
    )


def build(
    root: Node, schema: FeatureSchema, info: TypeInfo, source: str | None = None
) -> tuple[Fn, bool]:
    """Closure tree of a type-checked expression, and whether it is constant.

    Raises SpecError ``number`` for a constant sub-expression that is not finite (quoted from
    ``source`` when the spans index into it).
    """
    probe = torch.zeros((1, schema.dim), dtype=torch.float64)

    def make(node: Node, kids: list[tuple[Fn, bool]]) -> tuple[Fn, bool]:
        fns = [k[0] for k in kids]
        const = all(k[1] for k in kids)
        fn: Fn
        if isinstance(node, Number):
            return _const_cache(_number(float(node.value))), True
        if isinstance(node, Feature):
            sl = schema.slice(node.name)
            return _feature(sl.start, sl.stop, node.prev), False
        if isinstance(node, Vector):
            fn = _vector(fns)
        elif isinstance(node, Component):
            dim = info.of(node.operand).dim
            assert dim is not None
            fn = _component(fns[0], node.index % dim)
        elif isinstance(node, Unary):
            fn = _unary(torch.neg if node.op == "-" else _not, fns[0])
        elif isinstance(node, Binary):
            fn = _binary(_BINARY[node.op], fns[0], fns[1])
        elif isinstance(node, Call):
            arg_types = [info.of(a) for a in node.args]
            pair = arg_types[:2] if node.func in ("dist", "dist1", "dot", "within") else arg_types
            fn = _call(node, fns, any(t.dim is not None for t in pair))
        else:  # pragma: no cover - the type checker rejects unknown nodes first
            raise TypeError(f"not a spec AST node: {type(node).__name__}")
        if not const:
            return fn, False
        fn = _const_cache(fn)
        _check_constant(node, fn, probe, source)
        return fn, True

    return fold(root, make)


@dataclass(eq=False, repr=False, slots=True)
class CompiledReward:
    """A reward ``r(s, s_next) -> (B,)``, compiled once from an expression.

    Call it with two tensors of the same shape ``(B, D)`` (any leading batch shape
    works; ``D = schema.dim``). Floating dtypes are kept (the constants are made in
    the input's dtype and device); other dtypes are converted to torch's default
    float dtype. The whole batch is evaluated with vectorised torch ops.
    """

    source: str
    ast: Node
    schema: FeatureSchema
    _fn: Fn
    _const: bool
    uses_prev: bool
    spec_hash: str

    def __call__(self, s: Tensor, s_next: Tensor) -> Tensor:
        s, s_next = self._check(s, s_next)
        out = self._fn(s, s_next)
        batch = s_next.shape[:-1]
        if out.dim() > 0:
            out = out.squeeze(-1)
        if self._const or out.shape != batch:
            return out.expand(batch).clone()
        if _shares_storage(out, s) or _shares_storage(out, s_next):
            out = out.clone()  # e.g. ``pos.x``: never hand out a view of the input
        return out

    def _check(self, s: Any, s_next: Any) -> tuple[Tensor, Tensor]:
        if not isinstance(s, Tensor) or not isinstance(s_next, Tensor):
            raise TypeError("a compiled reward takes two tensors (s, s_next)")
        if s.shape != s_next.shape:
            raise ValueError(
                f"s and s_next must have the same shape, got {tuple(s.shape)} and "
                f"{tuple(s_next.shape)}"
            )
        if s_next.dim() == 0 or s_next.shape[-1] != self.schema.dim:
            raise ValueError(
                f"states must have shape (B, {self.schema.dim}) for schema "
                f"{self.schema.to_dict()}, got {tuple(s_next.shape)}"
            )
        if s.device != s_next.device:
            raise ValueError(f"s is on {s.device} but s_next is on {s_next.device}")
        if not s_next.is_floating_point() or not s.is_floating_point():
            dtype = torch.get_default_dtype()
            if s_next.is_floating_point():
                dtype = s_next.dtype
            s, s_next = s.to(dtype), s_next.to(dtype)
        elif s.dtype != s_next.dtype:
            dtype = torch.promote_types(s.dtype, s_next.dtype)
            s, s_next = s.to(dtype), s_next.to(dtype)
        return s, s_next

    def __reduce__(self) -> tuple[Any, ...]:
        # Closures do not pickle; the AST does, so a pickled reward is recompiled on load
        # (e.g. when sent to a process pool).
        return (_recompile, (self.ast, self.schema.to_dict(), self.source, self.spec_hash))

    def __repr__(self) -> str:
        return f"CompiledReward({self.source!r}, schema={self.schema.to_dict()!r})"


def _recompile(ast: Node, schema: dict[str, int], source: str, spec_hash: str) -> CompiledReward:
    return compile_ast(ast, schema, source=source, spec_hash=spec_hash)


def compile_ast(
    root: Node, schema: SchemaLike, *, source: str | None = None, spec_hash: str = ""
) -> CompiledReward:
    """Type-check and compile an AST (parsed, or built by hand) into a reward."""
    schema = FeatureSchema.coerce(schema)
    count = 0
    for node in walk(root):  # iterative, and stops at the limit even for huge hand-built trees
        count += 1
        if count > MAX_NODES:
            raise SpecError("limit", f"the expression has more than {MAX_NODES} nodes", root.span)
        if isinstance(node, Number) and not math.isfinite(node.value):
            raise SpecError("number", f"the number {node.value} is not finite", node.span)
    if depth(root) > MAX_DEPTH:
        raise SpecError("limit", f"the expression is nested more than {MAX_DEPTH} deep", root.span)
    info = check_reward(root, schema)
    fn, const = build(root, schema, info, source)
    text = source if source is not None else to_source(root)
    logger.debug("compiled %r (%d nodes) against %s", text, count, schema.to_dict())
    return CompiledReward(text, root, schema, fn, const, uses_prev(root), spec_hash)


def _shares_storage(a: Tensor, b: Tensor) -> bool:
    try:
        return a.untyped_storage().data_ptr() == b.untyped_storage().data_ptr()
    except RuntimeError:  # pragma: no cover - tensors without storage (e.g. meta)
        return False
