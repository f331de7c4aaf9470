"""Where a spec error sits in the text a user typed, so the page can underline it.

A ``SpecError`` (trainer/spec) carries ``location``, the JSON path of the expression or field
in the task (``"reward"``, ``"waypoints[1].reward"``, ``"goal.feature"``), and ``span``, the
character offsets inside that expression. The text in the form is the task as the user wrote
it (any spacing, any escapes), so the path is found by scanning that text, and the span is
carried from the decoded string to its raw characters. A bare expression (text not starting
with ``{``) is the task ``{"reward": text}``: its spans are offsets into the text itself.
"""

from __future__ import annotations

import contextlib
import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

_WS = re.compile(r"[ \t\n\r]*")
_NUMBER = re.compile(r"-?(?:0|[1-9]\d*)(?:\.\d+)?(?:[eE][-+]?\d+)?")
_ESCAPE_LEN = {"u": 6}  # \uXXXX; every other escape is two characters


class _Stop(Exception):
    pass


@dataclass(frozen=True)
class SpecText:
    """The task parsed from the form's text, and whether the text was a bare expression."""

    task: Any
    bare: bool


def parse_spec_text(text: str) -> SpecText:
    """The task a form's text holds: JSON, or a bare reward expression. ValueError (a
    ``json.JSONDecodeError``, with its position) for text that starts like JSON and is not."""
    if not text.lstrip().startswith("{"):
        return SpecText({"reward": text}, bare=True)
    return SpecText(json.loads(text), bare=False)


def _path(parts: list[str | int]) -> str:
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
    return out


def value_spans(text: str) -> dict[str, tuple[int, int]]:
    """Raw (start, end) of every value in the JSON ``text``, by path (``"goal.target[0]"``).
    Partial for text that is not JSON (what was scanned before the problem)."""
    spans: dict[str, tuple[int, int]] = {}

    def skip(i: int) -> int:
        m = _WS.match(text, i)
        return m.end() if m else i

    def string_end(i: int) -> int:  # i at the opening quote
        j = i + 1
        while j < len(text):
            c = text[j]
            if c == "\\":
                j += _ESCAPE_LEN.get(text[j + 1 : j + 2], 2)
            elif c == '"':
                return j + 1
            else:
                j += 1
        raise _Stop

    def items(i: int, close: str, item: Callable[[int, int], int]) -> int:
        """An object's or array's items after its opening bracket, through ``close``:
        ``item(i, k)`` reads the k-th from ``i`` and returns where it ends."""
        i = skip(i)
        if text[i : i + 1] == close:
            return i + 1
        k = 0
        while True:
            i = skip(item(skip(i), k))
            k += 1
            if text[i : i + 1] == ",":
                i += 1
            elif text[i : i + 1] == close:
                return i + 1
            else:
                raise _Stop

    def member(i: int, parts: list[str | int]) -> int:  # i at the key's opening quote
        if text[i : i + 1] != '"':
            raise _Stop
        end = string_end(i)
        key = json.loads(text[i:end])
        i = skip(end)
        if text[i : i + 1] != ":":
            raise _Stop
        return value(i + 1, [*parts, key])

    def value(i: int, parts: list[str | int]) -> int:
        i = skip(i)
        start = i
        if i >= len(text):
            raise _Stop
        c = text[i]
        if c == "{":
            i = items(i + 1, "}", lambda j, _: member(j, parts))
        elif c == "[":
            i = items(i + 1, "]", lambda j, k: value(j, [*parts, k]))
        elif c == '"':
            i = string_end(i)
        else:
            m = _NUMBER.match(text, i)
            for word in ("true", "false", "null"):
                if text.startswith(word, i):
                    i += len(word)
                    break
            else:
                if not m:
                    raise _Stop
                i = m.end()
        spans[_path(parts)] = (start, i)
        return i

    with contextlib.suppress(_Stop, ValueError):
        value(0, [])
    return spans


def raw_offset(literal: str, index: int) -> int:
    """The offset in the raw string literal ``literal`` (quotes included) of character
    ``index`` of its decoded value."""
    j, n = 1, 0
    while j < len(literal) - 1 and n < index:
        if literal[j] == "\\":
            step = _ESCAPE_LEN.get(literal[j + 1 : j + 2], 2)
            # a surrogate pair is one character of the value, written as two escapes
            if step == 6 and 0xD800 <= int(literal[j + 2 : j + 6] or "0", 16) < 0xDC00:
                step = 12
            j += step
        else:
            j += 1
        n += 1
    return j


def error_span(
    text: str, bare: bool, location: str | None, span: list[int] | tuple[int, int] | None
) -> tuple[int, int] | None:
    """Raw (start, end) in ``text`` to underline for an error at ``location`` / ``span``:
    the span inside the expression, or the whole value at ``location`` when there is no
    span; None when neither can be placed."""
    if bare:
        if location not in (None, "reward") or span is None:
            return None
        start, end = int(span[0]), int(span[1])
        return max(0, min(start, len(text))), max(0, min(end, len(text)))
    if location is None:
        return None
    where = value_spans(text).get(location)
    if where is None:
        return None
    start, end = where
    if span is None or text[start : start + 1] != '"':
        return where
    literal = text[start:end]
    return start + raw_offset(literal, int(span[0])), start + raw_offset(literal, int(span[1]))


def split_at(text: str, mark: tuple[int, int] | None) -> tuple[str, str, str] | None:
    """``text`` cut around ``mark``: (before, marked, after); an empty span marks nothing but
    keeps its place (the page draws a caret there)."""
    if mark is None:
        return None
    start, end = mark
    return text[:start], text[start:end], text[end:]
