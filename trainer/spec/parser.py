"""Source text -> our AST, with every limit enforced before it could be exceeded.

Three stages, each bounded:

1. the length check (before anything else);
2. a linear pre-scan over the characters (``trainer.spec.prescan``) that rejects bad
   characters, too many tokens, too many leaves, too deep brackets and too long
   runs of prefix operators, so the parser only ever sees small, shallow inputs;
3. Lark's LALR(1) parser (a loop over a stack, never recursive) with an inline
   transformer that builds our frozen nodes bottom-up and stops at the first node
   that would exceed the node or depth limit.

Spans are computed from token positions (``Token.start_pos/end_pos``) as the nodes
are built, which gives the same spans as Lark's ``propagate_positions`` at half
the parsing cost.
"""

from __future__ import annotations

import functools
import logging
import math
import re
from dataclasses import dataclass
from typing import Any

from lark import Lark, Token, Transformer
from lark.exceptions import UnexpectedCharacters, UnexpectedInput, UnexpectedToken

from trainer.spec.ast import COMPONENTS, Binary, Call, Component, Feature, Node, Number, Unary
from trainer.spec.ast import Vector as VectorNode
from trainer.spec.errors import Span, SpecError
from trainer.spec.grammar import GRAMMAR, TERMINAL_NAMES
from trainer.spec.limits import MAX_DEPTH, MAX_NODES, MAX_SOURCE_LENGTH
from trainer.spec.prescan import NONFINITE_NAMES, PYTHON_WORDS, bad_char, prescan

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class _Built:
    """A node under construction, with the facts the limits and index checks need."""

    node: Node
    depth: int
    count: int
    int_literal: bool = False


def _span_of(item: Any) -> Span:
    if isinstance(item, Token):
        start = item.start_pos if item.start_pos is not None else 0
        end = item.end_pos if item.end_pos is not None else start
        return (start, end)
    assert isinstance(item, _Built) and item.node.span is not None
    return item.node.span


def _make(node_cls: Any, *args: Any, parts: list[Any], kids: list[_Built], **kw: Any) -> _Built:
    span = (_span_of(parts[0])[0], _span_of(parts[-1])[1])
    depth = 1 + max((k.depth for k in kids), default=0)
    count = 1 + sum(k.count for k in kids)
    if depth > MAX_DEPTH:
        raise SpecError("limit", f"the expression is nested more than {MAX_DEPTH} deep", span)
    if count > MAX_NODES:
        raise SpecError("limit", f"the expression has more than {MAX_NODES} nodes", span)
    return _Built(node_cls(*args, span=span), depth, count, **kw)


class _Builder(Transformer[Token, _Built]):
    """Inline LALR callbacks: children are Tokens and already-built nodes. Stateless."""

    def number(self, c: list[Any]) -> _Built:
        tok: Token = c[0]
        text = str(tok)
        value = float(text)  # decimal text only (the lexer saw to that): never slow
        if not math.isfinite(value):
            shown = text if len(text) <= 24 else text[:20] + "..."
            raise SpecError(
                "number", f"the number {shown} is out of range (not a finite float)", _span_of(tok)
            )
        return _make(Number, value, parts=c, kids=[], int_literal=text.isdigit())

    def true(self, c: list[Any]) -> _Built:
        return _make(Number, 1.0, parts=c, kids=[])

    def false(self, c: list[Any]) -> _Built:
        return _make(Number, 0.0, parts=c, kids=[])

    def name(self, c: list[Any]) -> _Built:
        tok: Token = c[0]
        if str(tok).lower() in NONFINITE_NAMES:
            raise SpecError(
                "number", f"'{tok}' is not allowed: numbers must be finite", _span_of(tok)
            )
        return _make(Feature, str(tok), parts=c, kids=[])

    def prev_name(self, c: list[Any]) -> _Built:
        return _make(Feature, str(c[1]), True, parts=c, kids=[])

    def component(self, c: list[Any]) -> _Built:
        operand: _Built = c[0]
        tok: Token = c[1]
        comp = str(tok)
        if comp not in COMPONENTS:
            shown = comp if len(comp) <= 40 else comp[:37] + "..."
            if comp.startswith("_"):
                msg = f"'.{shown}': attribute access is not part of the language"
            else:
                msg = f"'.{shown}' is not a component"
            raise SpecError(
                "unknown_name",
                f"{msg}; use .x, .y, .z, .w or an index such as [0]",
                (_span_of(tok)[0] - 1, _span_of(tok)[1]),
            )
        return _make(Component, operand.node, COMPONENTS[comp], parts=c, kids=[operand])

    def index(self, c: list[Any]) -> _Built:
        operand: _Built = c[0]
        idx: _Built = c[2]
        if not (idx.int_literal and isinstance(idx.node, Number)):
            raise SpecError(
                "index", "an index must be an integer literal, such as [0] or [-1]", _span_of(idx)
            )
        value = idx.node.value
        if abs(value) > 2**31:
            raise SpecError("index", f"the index {value:g} is out of range", _span_of(idx))
        return _make(Component, operand.node, int(value), parts=c, kids=[operand])

    def unary(self, c: list[Any]) -> _Built:
        op = str(c[0])
        operand: _Built = c[1]
        if op == "+":
            return operand
        node = operand.node
        if op == "-" and isinstance(node, Number):
            # A negative literal is one number, so that "[-0.5]" is Vector(Number(-0.5)).
            return _make(Number, -node.value, parts=c, kids=[], int_literal=operand.int_literal)
        return _make(Unary, op, node, parts=c, kids=[operand])

    def binary(self, c: list[Any]) -> _Built:
        left: _Built = c[0]
        right: _Built = c[2]
        return _make(Binary, str(c[1]), left.node, right.node, parts=c, kids=[left, right])

    def args(self, c: list[Any]) -> list[_Built]:
        return list(c)

    def call(self, c: list[Any]) -> _Built:
        args: list[_Built] = c[1] or []
        nodes = tuple(a.node for a in args)
        return _make(Call, str(c[0]), nodes, parts=[c[0], c[2]], kids=args)

    def vector(self, c: list[Any]) -> _Built:
        items: list[_Built] = c[1]
        nodes = tuple(a.node for a in items)
        return _make(VectorNode, nodes, parts=[c[0], c[2]], kids=items)


@functools.cache
def _get_parser() -> Lark:
    """The shared LALR parser with the builder inlined (thread-safe: the builder is stateless)."""
    return Lark(
        GRAMMAR,
        parser="lalr",
        # The basic lexer keeps keywords reserved everywhere; a contextual lexer would
        # read "not" as a name where the keyword cannot appear (e.g. "a + not b").
        lexer="basic",
        transformer=_Builder(),
        maybe_placeholders=True,
    )


def _describe_token(tok: Token) -> str:
    if tok.type == "$END":
        return "end of the expression"
    if tok.type == "NAME":
        return f"name '{tok}'"
    if tok.type == "NUMBER":
        text = str(tok)
        return f"number {text if len(text) <= 24 else text[:20] + '...'}"
    return f"'{tok}'"


_OPERATOR_TERMINALS = frozenset(
    {"MUL_OP", "POW", "ADD_OP", "AND", "OR", "COMP_OP", "DOT", "LSQB", "LPAR"}
)


def _expected(err: UnexpectedToken) -> str:
    try:
        accepts = set(err.interactive_parser.accepts())
    except Exception:  # pragma: no cover - best effort only
        accepts = set(err.expected)
    if {"NAME", "NUMBER"} <= accepts:
        return "an expression"
    head: list[str] = []
    if len(accepts & _OPERATOR_TERMINALS) >= 3:
        accepts -= _OPERATOR_TERMINALS
        head.append("an operator")
    names = head + sorted(TERMINAL_NAMES.get(a, a) for a in accepts)
    if not names:
        return "nothing more"
    return ", ".join(names[:-1]) + (" or " if len(names) > 1 else "") + names[-1]


def _syntax_error(src: str, err: UnexpectedInput) -> SpecError:
    if isinstance(err, UnexpectedCharacters):
        return bad_char(src, err.pos_in_stream or 0)
    if not isinstance(err, UnexpectedToken):  # pragma: no cover - LALR raises the two above
        return SpecError("syntax", "the expression is not valid", (len(src), len(src)))
    tok = err.token
    if tok.type == "$END":
        pos = len(src)
        span = (pos, pos)
    else:
        pos = tok.start_pos if tok.start_pos is not None else 0
        span = (pos, tok.end_pos if tok.end_pos is not None else pos + len(tok))
    if not src.strip():
        return SpecError("syntax", "the expression is empty", span)
    before = src[:pos].rstrip()
    message = f"unexpected {_describe_token(tok)}; expected {_expected(err)}"
    if re.search(r"(?:^|[^A-Za-z0-9_.])prev$", before):
        message += " ('prev' must be followed by a feature, e.g. prev.pos)"
    elif tok.type == "COMP_OP" and before[-1:] in ("<", ">"):
        message += f" (there is no '{before[-1]}{tok}' operator)"
    elif tok.type == "COMP_OP":
        message += " (comparisons do not chain; combine them with 'and')"
    elif tok.type == "NAME" and str(tok) in PYTHON_WORDS:
        message += f" ('{tok}' is Python, not part of the spec language)"
    elif tok.type == "NOT":
        message += " (wrap 'not ...' in parentheses here: it binds more loosely than arithmetic)"
    elif tok.type == "LPAR":
        message += " (only built-in functions can be called, by name)"
    elif tok.type == "$END":
        message = "the expression ends too early; expected " + _expected(err)
    return SpecError("syntax", message, span)


def parse_expression(src: str) -> Node:
    """Parse one reward expression into our AST (no schema needed).

    Raises :class:`SpecError` (codes ``syntax``, ``limit``, ``number``, ``index``,
    ``unknown_name``) and nothing else for any string input.
    """
    if not isinstance(src, str):
        raise TypeError(f"an expression must be a str, not {type(src).__name__}")
    if len(src) > MAX_SOURCE_LENGTH:
        raise SpecError(
            "limit",
            f"the expression is {len(src)} characters long; the limit is {MAX_SOURCE_LENGTH}",
            (MAX_SOURCE_LENGTH, len(src)),
        )
    prescan(src)
    if not src.strip():
        raise SpecError("syntax", "the expression is empty", (0, len(src)))
    try:
        built = _get_parser().parse(src)
    except UnexpectedInput as err:
        raise _syntax_error(src, err) from None
    except RecursionError:  # pragma: no cover - the pre-scan makes this unreachable
        raise SpecError("limit", "the expression is nested too deeply", None) from None
    assert isinstance(built, _Built)
    logger.debug("parsed %d nodes, depth %d", built.count, built.depth)
    return built.node
