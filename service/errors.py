"""Service errors and the one JSON error shape ``{"error": {"code", "message", "detail"}}``.

Building an error response never fails: details are made JSON-safe (non-finite floats become
null), and anything that still cannot be encoded falls back to a fixed body. JSON bodies are
strict: NaN, Infinity and numbers that overflow a float (1e999) are refused anywhere in them
with a 422 naming the field (``reject_non_finite_json``), as RFC 8259 has no such numbers.
"""

from __future__ import annotations

import email.message
import logging
import math
import sys
from typing import Any

from fastapi import Depends, FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.jsonsafe import json_safe

log = logging.getLogger(__name__)


class ServiceError(Exception):
    status_code = 400
    code = "bad_request"

    def __init__(
        self,
        message: str,
        *,
        code: str | None = None,
        detail: Any = None,
        status_code: int | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        if code is not None:
            self.code = code
        if status_code is not None:
            self.status_code = status_code
        self.detail = detail
        self.headers = headers


class NotFound(ServiceError):
    status_code = 404
    code = "not_found"


class Conflict(ServiceError):
    status_code = 409
    code = "conflict"


class Invalid(ServiceError):
    status_code = 422
    code = "invalid_request"


class Unauthorized(ServiceError):
    status_code = 401
    code = "unauthorized"

    def __init__(self, message: str = "a valid bearer token is required", **kw: Any) -> None:
        kw.setdefault("headers", {"WWW-Authenticate": "Bearer"})
        super().__init__(message, **kw)


class ArtifactCorrupted(ServiceError):
    """A stored library version whose files do not match its manifest (or are missing)."""

    status_code = 409
    code = "artifact_corrupted"


def error_body(code: str, message: str, detail: Any = None) -> dict[str, Any]:
    return {
        "error": {"code": code, "message": message, "detail": json_safe(jsonable_encoder(detail))}
    }


def error_response(
    status: int, code: str, message: str, detail: Any = None, headers: dict[str, str] | None = None
) -> JSONResponse:
    """The JSON error response; whatever ``detail`` holds, this returns one (detail dropped,
    then a fixed message, if it cannot be encoded)."""
    try:
        return JSONResponse(error_body(code, message, detail), status_code=status, headers=headers)
    except Exception:  # noqa: BLE001 - an error handler must answer
        log.exception(
            "could not encode the %d %s error; answering without its detail", status, code
        )
    try:
        return JSONResponse(
            error_body(code, str(message), None), status_code=status, headers=headers
        )
    except Exception:  # noqa: BLE001
        return JSONResponse(error_body(code, code.replace("_", " "), None), status_code=status)


_HTTP_CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    406: "not_acceptable",
    409: "conflict",
    413: "payload_too_large",
    415: "unsupported_media_type",
    422: "invalid_request",
    429: "too_many_requests",
}


MAX_ERRORS = 50  # validation errors echoed in one response


def _echo(inp: Any) -> bool:
    """Echo small, encodable scalar inputs only: a huge body must not be mirrored back, and a
    non-finite float (or an int too long to print) cannot be encoded."""
    if inp is None or isinstance(inp, bool):
        return True
    if isinstance(inp, float):
        return math.isfinite(inp)
    if isinstance(inp, int):
        return inp.bit_length() <= 256
    return isinstance(inp, str) and len(inp) <= 200


def _loc_part(part: Any) -> str | int:
    if isinstance(part, int) and not isinstance(part, bool):
        return part
    return str(part)[:200]


def _clean_validation_errors(errors: Any) -> list[dict[str, Any]]:
    out = []
    for e in list(errors)[:MAX_ERRORS]:
        if not isinstance(e, dict):
            continue
        loc = e.get("loc", ())
        item: dict[str, Any] = {
            "loc": [_loc_part(p) for p in (loc if isinstance(loc, list | tuple) else (loc,))],
            "msg": str(e.get("msg", ""))[:1000],
            "type": str(e.get("type", "")),
        }
        if "input" in e and _echo(e["input"]):
            item["input"] = e["input"]
        out.append(item)
    return out


def format_loc(loc: list[str | int]) -> str:
    """``["body", "task", "target", 0]`` -> ``"body.task.target[0]"``."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out


def _validation_response(exc: RequestValidationError) -> JSONResponse:
    raw = exc.errors()
    errors = _clean_validation_errors(raw)
    first: dict[str, Any] = errors[0] if errors else {"loc": [], "msg": "invalid request"}
    where = format_loc(first["loc"])
    msg = f"{where}: {first['msg']}" if where else str(first["msg"])
    if len(raw) > 1:
        msg += f" (and {len(raw) - 1} more)"
    return error_response(422, "validation_error", msg, errors)


# --- strict JSON bodies ---------------------------------------------------------------------

_FLOAT_MAX = sys.float_info.max


def _non_finite(value: Any) -> str | None:
    """Why a parsed JSON value is not a finite number, or None when it is fine."""
    if isinstance(value, float):
        if math.isnan(value):
            return "NaN is not allowed: JSON numbers must be finite"
        if math.isinf(value):
            return (
                "Infinity, -Infinity and numbers too large for a float (such as 1e999) are not "
                "allowed: JSON numbers must be finite"
            )
    elif isinstance(value, int) and not isinstance(value, bool) and abs(value) > _FLOAT_MAX:
        return "the number is too large for a float: JSON numbers must be finite"
    return None


# A JSON path as a linked list (parent, key): pushing a child costs O(1) whatever the depth.
_Path = tuple[Any, str | int] | None


def _unlink(path: _Path) -> list[str | int]:
    out: list[str | int] = []
    while path is not None:
        path, key = path
        out.append(key)
    return out[::-1]


def find_non_finite(body: Any) -> tuple[list[str | int], str] | None:
    """The JSON path of the first non-finite number in a parsed body (document order) and
    why, or None. Iterative, linear in the body's size whatever its nesting."""
    stack: list[tuple[_Path, Any]] = [(None, body)]
    while stack:
        path, value = stack.pop()
        if isinstance(value, dict):
            stack.extend(((path, str(k)), v) for k, v in reversed(list(value.items())))
        elif isinstance(value, list):
            stack.extend(((path, i), v) for i, v in reversed(list(enumerate(value))))
        elif (why := _non_finite(value)) is not None:
            return _unlink(path), why
    return None


def _is_json(content_type: str | None) -> bool:
    if not content_type:
        return True  # FastAPI may parse a body without a content type as JSON
    message = email.message.Message()
    message["content-type"] = content_type
    sub = message.get_content_subtype()
    return message.get_content_maintype() == "application" and (
        sub == "json" or sub.endswith("+json")
    )


async def reject_non_finite_json(request: Request) -> None:
    """A 422 naming the field for NaN, Infinity or an overflowing number in a JSON body.

    Runs as an app-wide dependency, after FastAPI has parsed the body (``request.json()`` is
    cached, so nothing is parsed twice) and before any route's own dependencies. Routes
    without a body field (streamed uploads) are not read.
    """
    route = request.scope.get("route")
    if getattr(route, "body_field", None) is None or not _is_json(
        request.headers.get("content-type")
    ):
        return
    try:
        body = await request.json()
    except Exception:  # noqa: BLE001 - FastAPI answers a body it could not parse itself
        return
    found = find_non_finite(body)
    if found is None:
        return
    path, why = found
    raise RequestValidationError(
        [{"type": "finite_number", "loc": ("body", *path), "msg": why, "input": None}]
    )


def install_handlers(app: FastAPI) -> None:
    """The error handlers, and the strict-JSON check as an app-wide dependency. Call it before
    the routers are included: included routes take the app's dependencies at that point."""
    app.router.dependencies.append(Depends(reject_non_finite_json))

    @app.exception_handler(ServiceError)
    async def _service_error(_req: Request, exc: ServiceError) -> JSONResponse:
        return error_response(exc.status_code, exc.code, exc.message, exc.detail, exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_req: Request, exc: RequestValidationError) -> JSONResponse:
        try:
            return _validation_response(exc)
        except Exception:  # noqa: BLE001 - the last resort: this handler never fails
            log.exception("could not describe a validation error")
            return error_response(422, "validation_error", "the request is not valid")

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(_req: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = _HTTP_CODES.get(exc.status_code, "http_error")
        message = exc.detail if isinstance(exc.detail, str) else code.replace("_", " ")
        return error_response(
            exc.status_code, code, message, None, dict(exc.headers) if exc.headers else None
        )

    @app.exception_handler(Exception)
    async def _unhandled(_req: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error: %s", exc)
        return error_response(500, "internal_error", "internal server error")
