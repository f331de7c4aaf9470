"""The spec language's own AST: small frozen dataclasses, each with its source span.

``span`` is excluded from equality and hashing, so two expressions that mean the
same thing compare equal wherever they came from (e.g. a ``goal`` shorthand and the
expression it stands for). Walkers here are iterative, so even a very deep tree
built by hand never reaches Python's recursion limit.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TypeVar

from trainer.spec.errors import Span

T = TypeVar("T")

#: Component names and the index each stands for.
COMPONENTS: dict[str, int] = {"x": 0, "y": 1, "z": 2, "w": 3}

UNARY_OPS = ("-", "not")
ARITH_OPS = ("+", "-", "*", "/", "**")
COMPARE_OPS = ("<", "<=", ">", ">=", "==", "!=")
LOGIC_OPS = ("and", "or")
BINARY_OPS = ARITH_OPS + COMPARE_OPS + LOGIC_OPS


@dataclass(frozen=True)
class Node:
    """Base of all nodes. ``span`` = (start, end) character offsets, or None."""

    span: Span | None = field(default=None, compare=False, repr=False, kw_only=True)

    def children(self) -> tuple[Node, ...]:
        return ()


@dataclass(frozen=True)
class Number(Node):
    """A finite float literal (``true``/``false`` are 1.0/0.0)."""

    value: float


@dataclass(frozen=True)
class Feature(Node):
    """A named feature of the state reached (``pos``), or of the previous state (``prev.pos``)."""

    name: str
    prev: bool = False


@dataclass(frozen=True)
class Vector(Node):
    """A vector literal ``[a, b, ...]`` of scalar expressions."""

    items: tuple[Node, ...]

    def children(self) -> tuple[Node, ...]:
        return self.items


@dataclass(frozen=True)
class Component(Node):
    """One component of a vector: ``v.x`` is ``Component(v, 0)``; ``v[-1]`` keeps -1."""

    operand: Node
    index: int

    def children(self) -> tuple[Node, ...]:
        return (self.operand,)


@dataclass(frozen=True)
class Unary(Node):
    """``-a`` or ``not a`` (unary plus is dropped by the parser)."""

    op: str
    operand: Node

    def children(self) -> tuple[Node, ...]:
        return (self.operand,)


@dataclass(frozen=True)
class Binary(Node):
    """An arithmetic, comparison or logical operator applied to two operands."""

    op: str
    left: Node
    right: Node

    def children(self) -> tuple[Node, ...]:
        return (self.left, self.right)


@dataclass(frozen=True)
class Call(Node):
    """A call of one of the built-in functions."""

    func: str
    args: tuple[Node, ...]

    def children(self) -> tuple[Node, ...]:
        return self.args


def fold(root: Node, fn: Callable[[Node, list[T]], T]) -> T:
    """Post-order fold without recursion: ``fn(node, results_of_children)``."""
    stack: list[tuple[Node, bool]] = [(root, False)]
    results: list[T] = []
    while stack:
        node, expanded = stack.pop()
        kids = node.children()
        if expanded:
            n = len(kids)
            args = results[len(results) - n :] if n else []
            if n:
                del results[len(results) - n :]
            results.append(fn(node, args))
        else:
            stack.append((node, True))
            stack.extend((k, False) for k in reversed(kids))
    return results[0]


def walk(root: Node) -> Iterator[Node]:
    """Every node, pre-order, without recursion."""
    stack = [root]
    while stack:
        node = stack.pop()
        yield node
        stack.extend(reversed(node.children()))


def depth(root: Node) -> int:
    """Height of the tree (a leaf alone has depth 1)."""
    return fold(root, lambda _n, kids: 1 + max(kids, default=0))


def node_count(root: Node) -> int:
    return sum(1 for _ in walk(root))


def uses_prev(root: Node) -> bool:
    """Whether the expression reads the previous state ``s`` at all."""
    return any(isinstance(n, Feature) and n.prev for n in walk(root))


def to_source(root: Node) -> str:
    """Canonical source text; ``parse_expression(to_source(a)) == a`` for every parsed ``a``."""

    def show(node: Node, kids: list[str]) -> str:
        if isinstance(node, Number):
            text = repr(float(node.value))
            return f"({text})" if text.startswith("-") else text
        if isinstance(node, Feature):
            return f"prev.{node.name}" if node.prev else node.name
        if isinstance(node, Vector):
            return "[" + ", ".join(kids) + "]"
        if isinstance(node, Component):
            return f"{kids[0]}[{node.index}]"
        if isinstance(node, Unary):
            return f"(-{kids[0]})" if node.op == "-" else f"(not {kids[0]})"
        if isinstance(node, Binary):
            return f"({kids[0]} {node.op} {kids[1]})"
        if isinstance(node, Call):
            return f"{node.func}(" + ", ".join(kids) + ")"
        raise TypeError(f"not a spec AST node: {type(node).__name__}")

    return fold(root, show)
