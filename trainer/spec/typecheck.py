"""Static types of expressions: every node is a scalar or a vector of a known dimension."""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from dataclasses import dataclass

from trainer.spec.ast import (
    Binary,
    Call,
    Component,
    Feature,
    Node,
    Number,
    Unary,
    Vector,
    fold,
    to_source,
)
from trainer.spec.errors import SpecError
from trainer.spec.schema import FeatureSchema


@dataclass(frozen=True)
class ValueType:
    """``dim is None`` for a scalar, else a vector of ``dim`` components."""

    dim: int | None = None

    @property
    def is_scalar(self) -> bool:
        return self.dim is None

    def __str__(self) -> str:
        return "scalar" if self.dim is None else f"vector({self.dim})"


SCALAR = ValueType(None)


def vector(dim: int) -> ValueType:
    return ValueType(dim)


@dataclass(frozen=True)
class FunctionInfo:
    """Arity and shape rule of a built-in function."""

    signature: str
    min_args: int
    max_args: int | None  # None: no upper bound
    rule: str  # "same" | "scalar_of_pair" | "reduce" | "broadcast" | "within"
    doc: str


#: The built-in functions. Elementwise ones broadcast scalars against vectors.
FUNCTIONS: dict[str, FunctionInfo] = {
    "dist": FunctionInfo("dist(a, b)", 2, 2, "scalar_of_pair", "L2 norm of a - b"),
    "dist1": FunctionInfo("dist1(a, b)", 2, 2, "scalar_of_pair", "L1 norm of a - b"),
    "dot": FunctionInfo("dot(a, b)", 2, 2, "scalar_of_pair", "sum of a * b"),
    "within": FunctionInfo("within(a, b, tol)", 3, 3, "within", "1 if dist(a, b) <= tol else 0"),
    "norm": FunctionInfo("norm(v)", 1, 1, "reduce", "L2 norm of v"),
    "sum": FunctionInfo("sum(v)", 1, 1, "reduce", "sum of the components of v"),
    "abs": FunctionInfo("abs(x)", 1, 1, "same", "absolute value, elementwise"),
    "exp": FunctionInfo("exp(x)", 1, 1, "same", "e ** x, elementwise"),
    "log": FunctionInfo("log(x)", 1, 1, "same", "natural logarithm, elementwise"),
    "sqrt": FunctionInfo("sqrt(x)", 1, 1, "same", "square root, elementwise"),
    "min": FunctionInfo("min(a, b, ...)", 2, None, "broadcast", "elementwise minimum"),
    "max": FunctionInfo("max(a, b, ...)", 2, None, "broadcast", "elementwise maximum"),
    "clip": FunctionInfo("clip(x, lo, hi)", 3, 3, "broadcast", "min(max(x, lo), hi)"),
    "where": FunctionInfo(
        "where(cond, a, b)", 3, 3, "broadcast", "a where cond != 0 else b, elementwise"
    ),
}


def unify(a: ValueType, b: ValueType) -> ValueType | None:
    """Broadcast two types: scalars stretch to vectors; vectors must agree."""
    if a.dim is None:
        return b
    if b.dim is None or a.dim == b.dim:
        return a
    return None


def shorten(name: str, limit: int = 40) -> str:
    """A name as shown in messages (very long names are cut)."""
    return name if len(name) <= limit else name[: limit - 3] + "..."


def did_you_mean(name: str, candidates: list[str]) -> str:
    close = difflib.get_close_matches(name, candidates, n=1, cutoff=0.6)
    if not close:
        lowered = {c.lower(): c for c in candidates}
        if name.lower() in lowered:
            close = [lowered[name.lower()]]
    return f"; did you mean '{close[0]}'?" if close else ""


@dataclass(frozen=True)
class TypeInfo:
    """The type of every node of one expression (keyed by ``id(node)``) and of its root."""

    root: ValueType
    types: Mapping[int, ValueType]

    def of(self, node: Node) -> ValueType:
        return self.types[id(node)]


def typecheck(root: Node, schema: FeatureSchema | Mapping[str, int]) -> TypeInfo:
    """Type every node against ``schema``; raise :class:`SpecError` on the first problem."""
    schema = FeatureSchema.coerce(schema)
    features = list(schema)
    types: dict[int, ValueType] = {}

    def check(node: Node, kids: list[ValueType]) -> ValueType:
        t = _type_of(node, kids, schema, features)
        types[id(node)] = t
        return t

    return TypeInfo(fold(root, check), types)


def check_reward(root: Node, schema: FeatureSchema | Mapping[str, int]) -> TypeInfo:
    """Like :func:`typecheck`, and the whole expression must be a scalar."""
    info = typecheck(root, schema)
    if not info.root.is_scalar:
        raise SpecError(
            "type",
            f"a reward must be a scalar, but this expression is a {info.root}; reduce it "
            "with norm(...), sum(...), dist(...) or pick a component such as .x",
            root.span,
        )
    return info


def _type_of(
    node: Node, kids: list[ValueType], schema: FeatureSchema, features: list[str]
) -> ValueType:
    if isinstance(node, Number):
        return SCALAR
    if isinstance(node, Feature):
        if node.name in schema:
            return vector(schema[node.name])
        shown = shorten(f"prev.{node.name}" if node.prev else node.name)
        if node.name in FUNCTIONS and not node.prev:
            msg = f"'{node.name}' is a function; call it, e.g. {FUNCTIONS[node.name].signature}"
            raise SpecError("unknown_name", msg, node.span)
        if node.name.lower() in ("true", "false") and not node.prev:
            hint = f"; did you mean '{node.name.lower()}'?"
        else:
            hint = did_you_mean(node.name, features)
        msg = f"unknown feature '{shown}'{hint}"
        msg += f" (the features are: {', '.join(features)})"
        raise SpecError("unknown_name", msg, node.span)
    if isinstance(node, Vector):
        for i, (item, t) in enumerate(zip(node.items, kids, strict=True)):
            if not t.is_scalar:
                raise SpecError(
                    "type", f"vector elements must be scalars, but element {i} is a {t}", item.span
                )
        return vector(len(node.items))
    if isinstance(node, Component):
        t = kids[0]
        if t.dim is None:
            raise SpecError(
                "type",
                f"component [{node.index}] needs a vector, but {_what(node.operand)} is a scalar",
                node.span,
            )
        if not -t.dim <= node.index < t.dim:
            raise SpecError(
                "index",
                f"index {node.index} is out of range for a {t} "
                f"(valid: 0..{t.dim - 1}, or -{t.dim}..-1)",
                node.span,
            )
        return SCALAR
    if isinstance(node, Unary):
        return kids[0]
    if isinstance(node, Binary):
        joined = unify(kids[0], kids[1])
        if joined is None:
            raise SpecError(
                "dimension",
                f"cannot apply '{node.op}' to a {kids[0]} and a {kids[1]}: dimensions differ",
                node.span,
            )
        return joined
    if isinstance(node, Call):
        return _type_of_call(node, kids, schema)
    raise TypeError(f"not a spec AST node: {type(node).__name__}")


def _what(node: Node) -> str:
    text = to_source(node)
    return f"'{text}'" if len(text) <= 40 else "the operand"


def _type_of_call(node: Call, kids: list[ValueType], schema: FeatureSchema) -> ValueType:
    info = FUNCTIONS.get(node.func)
    if info is None:
        if node.func in schema:
            msg = f"'{shorten(node.func)}' is a feature, not a function"
        else:
            hint = did_you_mean(node.func, list(FUNCTIONS))
            msg = f"unknown function '{shorten(node.func)}'{hint}"
        raise SpecError("unknown_function", msg, node.span)
    n = len(kids)
    if n < info.min_args or (info.max_args is not None and n > info.max_args):
        if info.max_args is None:
            need = f"at least {info.min_args} arguments"
        else:
            need = f"{info.min_args} argument{'s' if info.min_args != 1 else ''}"
        raise SpecError(
            "arity", f"{node.func} takes {need} ({info.signature}), but got {n}", node.span
        )
    if info.rule == "same":
        return kids[0]
    if info.rule == "reduce":
        return SCALAR
    if info.rule == "within" and not kids[2].is_scalar:
        raise SpecError(
            "type",
            f"the tolerance of within(a, b, tol) must be a scalar, not a {kids[2]}",
            node.args[2].span,
        )
    operands = kids[:2] if info.rule in ("scalar_of_pair", "within") else kids
    t = operands[0]
    for other in operands[1:]:
        u = unify(t, other)
        if u is None:
            shown = " and ".join(str(k) for k in operands)
            raise SpecError(
                "dimension",
                f"{node.func}: the arguments do not agree in dimension ({shown})",
                node.span,
            )
        t = u
    return SCALAR if info.rule in ("scalar_of_pair", "within") else t
