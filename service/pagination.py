"""Keyset pagination: opaque cursors (urlsafe base64 of a small JSON object) and ``paginate``.

Every list of the API pages the same way: rows in a fixed order of unique keys, ``limit`` per
page, and a ``next_cursor`` holding the key of a page's last row; the next page is the rows
strictly after that key. A list says how in one ``Keyset``: its ordering columns, the
direction, and what its cursors hold (``dump`` / ``load``).
"""

from __future__ import annotations

import base64
import binascii
import datetime as dt
import json
import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from sqlalchemy import ColumnElement, Select, and_, or_
from sqlalchemy.orm import InstrumentedAttribute, Session

from service.errors import Invalid

DEFAULT_LIMIT = 50
MAX_LIMIT = 200
MAX_INT = 2**31 - 1  # keys are 32-bit integer columns

T = TypeVar("T")
Key = tuple[Any, ...]


def _invalid() -> Invalid:
    return Invalid("the cursor is not valid for this list", code="invalid_cursor")


def encode_cursor(key: Any) -> str:
    raw = json.dumps({"k": key}, separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def decode_cursor(cursor: str | None, kind: type) -> Any:
    """The key stored in ``cursor`` (None for the first page); 422 for a cursor we did not make."""
    if cursor is None:
        return None
    try:
        raw = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4))
        key = json.loads(raw)["k"]
    except (binascii.Error, ValueError, KeyError, TypeError, UnicodeDecodeError):
        raise _invalid() from None
    if kind is int and (isinstance(key, bool) or not isinstance(key, int) or abs(key) > MAX_INT):
        raise _invalid()
    if kind is str and not isinstance(key, str):
        raise _invalid()
    return key


def aware_datetime(text: str) -> dt.datetime:
    """An ISO timestamp from a cursor; ValueError unless it has a time zone."""
    ts = dt.datetime.fromisoformat(text)
    if ts.tzinfo is None:
        raise ValueError("naive timestamp")
    return ts


def _first(key: Key) -> Any:
    return key[0]


def _one(value: Any) -> Key:
    return (value,)


@dataclass(frozen=True)
class Keyset:
    """The order of one list and the format of its cursors.

    ``columns``: ORM attributes, most significant first, unique together. ``kind``: the JSON
    type ``decode_cursor`` checks (int, str, or list for no check). ``dump``: the cursor
    payload for a row's key (default: the one column's value); ``load``: the key back from a
    payload, raising ValueError / TypeError / IndexError / KeyError for one we did not make.
    """

    columns: tuple[InstrumentedAttribute[Any], ...]
    descending: bool = False
    kind: type = str
    dump: Callable[[Key], Any] = _first
    load: Callable[[Any], Key] = _one

    def order(self) -> list[Any]:
        return [c.desc() if self.descending else c for c in self.columns]

    def beyond(self, key: Key) -> ColumnElement[bool]:
        """Rows strictly after ``key`` in this order (lexicographic over the columns)."""
        cmp = operator.lt if self.descending else operator.gt
        clause: ColumnElement[bool] = cmp(self.columns[-1], key[-1])
        for col, k in zip(reversed(self.columns[:-1]), reversed(key[:-1]), strict=True):
            clause = or_(cmp(col, k), and_(col == k, clause))
        return clause

    def key_of(self, row: Any) -> Key:
        return tuple(getattr(row, c.key) for c in self.columns)


def page_after(
    session: Session, query: Select[T], keyset: Keyset, after: Key | None, limit: int
) -> tuple[list[T], bool]:
    """At most ``limit`` rows of ``query`` after the key ``after`` (None: from the start) in
    ``keyset``'s order, and whether more follow."""
    q = query.order_by(*keyset.order()).limit(limit + 1)
    if after is not None:
        q = q.where(keyset.beyond(after))
    rows = list(session.scalars(q))
    return rows[:limit], len(rows) > limit


def paginate(
    session: Session, query: Select[T], keyset: Keyset, cursor: str | None, limit: int
) -> tuple[list[T], str | None]:
    """One page of ``query`` after ``cursor`` and the cursor of the next page (None on the
    last). A cursor this list did not make is a 422 ``invalid_cursor``."""
    payload = decode_cursor(cursor, keyset.kind)
    after: Key | None = None
    if payload is not None:
        try:
            after = keyset.load(payload)
        except (TypeError, ValueError, IndexError, KeyError):
            raise _invalid() from None
    rows, more = page_after(session, query, keyset, after, limit)
    return rows, encode_cursor(keyset.dump(keyset.key_of(rows[-1]))) if more else None
