"""Thin HTTP routes: validate, call a service function, shape the answer."""

from __future__ import annotations

from typing import Any

from fastapi import Response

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
        503: "Not ready",
    }
    return {c: {**_E, "description": descriptions.get(c, "Error")} for c in codes}


def writes(*codes: int, more: dict[int | str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """The options of a write operation: the bearer-token check, with its 401 (then the
    errors ``codes`` and the responses ``more``) among the documented responses."""
    return {"dependencies": [WriteAuth], "responses": {**errors(401, *codes), **(more or {})}}


def non_json(
    response_class: type[Response], media_type: str, description: str, *codes: int
) -> dict[str, Any]:
    """The options of an operation whose answer is not JSON: its response class, and its 200
    (then the errors ``codes``) among the documented responses."""
    ok = {"content": {media_type: {}}, "description": description}
    return {"response_class": response_class, "responses": {200: ok, **errors(*codes)}}
