"""Opaque keyset cursors: urlsafe base64 of a small JSON object."""

from __future__ import annotations

import base64
import binascii
import json
from typing import Any

from service.errors import Invalid

DEFAULT_LIMIT = 50
MAX_LIMIT = 200
MAX_INT = 2**31 - 1  # keys are 32-bit integer columns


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
        raise Invalid("the cursor is not valid for this list", code="invalid_cursor") from None
    if kind is int and (isinstance(key, bool) or not isinstance(key, int) or abs(key) > MAX_INT):
        raise Invalid("the cursor is not valid for this list", code="invalid_cursor")
    if kind is str and not isinstance(key, str):
        raise Invalid("the cursor is not valid for this list", code="invalid_cursor")
    return key
