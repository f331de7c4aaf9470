"""The parser's second stage: one linear pass over the characters (one C-level regex) that
rejects bad characters, too many tokens, too many leaves, too deep brackets and too long runs of
prefix operators, so the parser only ever sees small, shallow inputs; and the language's words.
"""

from __future__ import annotations

import re
import unicodedata

from trainer.spec.errors import SpecError
from trainer.spec.limits import MAX_DEPTH, MAX_NODES, MAX_TOKENS

#: Words that read as numbers but are not finite floats.
NONFINITE_NAMES = frozenset({"nan", "inf", "infinity"})

#: Reserved words of the language (cannot be feature names).
KEYWORDS = frozenset({"and", "or", "not", "prev", "true", "false"})

#: Python words that users may try; they get a clearer message.
PYTHON_WORDS = frozenset(
    {
        "if", "else", "elif", "for", "while", "in", "is", "lambda", "import", "from",
        "as", "def", "class", "return", "yield", "with", "del", "global", "nonlocal",
        "assert", "pass", "raise", "try", "except", "finally", "await", "async",
        "break", "continue",
    }
)  # fmt: skip

_SCAN = re.compile(
    r"""
    (?P<ws>[ \t\r\n]+)
  | (?P<num>(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?)
  | (?P<name>[A-Za-z_][A-Za-z0-9_]*)
  | (?P<op>\*\*|<=|>=|==|!=|[-+*/<>()\[\],.])
  | (?P<bad>.)
    """,
    re.VERBOSE | re.DOTALL,
)

_CHAR_HINTS: dict[str, str] = {
    "'": "strings are not part of the language",
    '"': "strings are not part of the language",
    ":": "slices and ':' are not supported; index with one integer, e.g. pos[0]",
    "=": "'=' is not an operator; compare with '==' (keyword arguments are not supported)",
    ";": "a reward is a single expression",
    "!": "write 'not x' for negation or '!=' for inequality",
    "&": "write 'and'",
    "|": "write 'or'",
    "^": "write '**' for powers",
    "%": "there is no '%' operator",
    "{": "there are no dicts or sets; vectors are written [a, b, c]",
    "}": "there are no dicts or sets; vectors are written [a, b, c]",
    "\\": "there are no line continuations or escapes",
    "#": "comments are not supported",
    "@": "there is no '@' operator; use dot(a, b)",
}


def _describe_char(ch: str) -> str:
    code = ord(ch)
    name = unicodedata.name(ch, "")
    label = f"U+{code:04X}" + (f" {name}" if name else "")
    if ch.isprintable() and not ch.isspace():
        return f"{ch!r} ({label})"
    return label


def bad_char(src: str, pos: int) -> SpecError:
    ch = src[pos]
    hint = _CHAR_HINTS.get(ch)
    if hint is None and ord(ch) > 127:
        hint = "only ASCII letters, digits and operators are allowed"
    text = f"unexpected character {_describe_char(ch)}"
    return SpecError("syntax", f"{text}; {hint}" if hint else text, (pos, pos + 1))


def prescan(src: str) -> None:
    """Reject, in one linear pass, everything that could make parsing slow or deep."""
    tokens = 0
    leaves = 0
    bracket_depth = 0
    prefix_run = 0
    operand_before = False  # whether the previous token ends an operand
    last = ""
    for m in _SCAN.finditer(src):
        kind = m.lastgroup
        if kind == "ws":
            continue
        if kind == "bad":
            raise bad_char(src, m.start())
        tokens += 1
        if tokens > MAX_TOKENS:
            raise SpecError(
                "limit", f"the expression has more than {MAX_TOKENS} tokens", (m.start(), len(src))
            )
        text = m.group()
        unary = False
        after_dot = last == "."
        last = text
        if kind == "num":
            leaves += 1
            operand_before = True
        elif kind == "name":
            if text in ("and", "or"):
                operand_before = False
            elif text == "not":
                unary = True
                operand_before = False
            elif text == "prev":
                operand_before = False
            elif text in PYTHON_WORDS and not after_dot:
                raise SpecError(
                    "syntax",
                    f"'{text}' is Python, not part of the spec language",
                    (m.start(), m.end()),
                )
            else:
                leaves += 1
                operand_before = True
        elif text in ("(", "["):
            bracket_depth += 1
            if bracket_depth > MAX_DEPTH:
                raise SpecError(
                    "limit", f"brackets are nested more than {MAX_DEPTH} deep", (m.start(), m.end())
                )
            operand_before = False
        elif text in (")", "]"):
            bracket_depth -= 1
            operand_before = True
        elif text in ("+", "-"):
            unary = not operand_before
            operand_before = False
        else:  # binary operators, ',' and '.' (a component name follows a dot)
            operand_before = False
        if unary:
            prefix_run += 1
            if prefix_run > MAX_DEPTH:
                raise SpecError(
                    "limit",
                    f"more than {MAX_DEPTH} prefix operators in a row",
                    (m.start(), m.end()),
                )
        else:
            prefix_run = 0
        if leaves > MAX_NODES:
            raise SpecError(
                "limit", f"the expression has more than {MAX_NODES} nodes", (m.start(), m.end())
            )
