"""Thin HTTP routes: validate, call a service function, shape the answer."""

from __future__ import annotations

from typing import Any

from service.api.deps import WriteAuth
from service.schemas import ErrorResponse

_E: dict[str, Any] = {"model": ErrorResponse}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI entries for the error responses an operation can give (one JSON shape)."""
    descriptions = {
        400: "Bad request",
        401: "Missing or invalid bearer token",
        404: "Not found",
        409: "Conflict (e.g. artifact_corrupted)",
        413: "Body over the size limit",
        422: "Invalid request",
        429: "Too many requests waiting (Retry-After says when to try again)",
        503: "Not ready",
        504: "The work ran past its deadline and was stopped",
    }
    return {c: {**_E, "description": descriptions.get(c, "Error")} for c in codes}


# The bearer-token check of every write operation (documented by ``writes``).
WRITE = [WriteAuth]


def writes(
    *codes: int, more: dict[int | str, dict[str, Any]] | None = None
) -> dict[int | str, Any]:
    """The documented responses of a write operation (``dependencies=WRITE``): its 401, then
    the errors ``codes`` and the responses ``more``."""
    return {**errors(401, *codes), **(more or {})}


def non_json(media_type: str, description: str, *codes: int) -> dict[int | str, Any]:
    """The documented responses of an operation whose answer is not JSON: its 200 in
    ``media_type``, then the errors ``codes``."""
    return {200: {"content": {media_type: {}}, "description": description}, **errors(*codes)}
