"""Thin HTTP routes: validate, call a service function, shape the answer."""

from __future__ import annotations

from typing import Any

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
