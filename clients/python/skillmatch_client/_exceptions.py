"""The SDK's exceptions: one base class, then by kind (connection, timeout, HTTP status).

The server answers every error with ``{"error": {"code", "message", "detail"}}``; an
:class:`APIStatusError` exposes those three fields, the status, the whole body and the
request id (the ``X-Request-Id`` response header, when the server sends one).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import httpx


class SkillmatchError(Exception):
    """Base class of every exception this SDK raises."""


class APIError(SkillmatchError):
    """An error tied to one HTTP request."""

    message: str
    request: httpx.Request | None

    def __init__(self, message: str, *, request: httpx.Request | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.request = request


class APIConnectionError(APIError):
    """The server could not be reached, or the connection broke before an answer came."""

    def __init__(
        self, message: str = "connection error", *, request: httpx.Request | None = None
    ) -> None:
        super().__init__(message, request=request)


class APITimeoutError(APIConnectionError):
    """The request timed out (after the retries, if any)."""

    def __init__(
        self, message: str = "request timed out", *, request: httpx.Request | None = None
    ) -> None:
        super().__init__(message, request=request)


class APIResponseValidationError(APIError):
    """A 2xx answer whose body does not match the expected model."""

    def __init__(self, message: str, *, response: httpx.Response, body: Any) -> None:
        super().__init__(message, request=response.request)
        self.response = response
        self.status_code = response.status_code
        self.body = body


class APIStatusError(APIError):
    """The server answered with a 4xx or 5xx status."""

    status_code: int
    response: httpx.Response
    body: Any
    code: str | None
    detail: Any
    request_id: str | None

    def __init__(self, message: str, *, response: httpx.Response, body: Any) -> None:
        super().__init__(message, request=response.request)
        self.response = response
        self.status_code = response.status_code
        self.body = body
        err = body.get("error") if isinstance(body, dict) else None
        err = err if isinstance(err, dict) else {}
        self.code = err.get("code") if isinstance(err.get("code"), str) else None
        self.detail = err.get("detail")
        self.request_id = response.headers.get("x-request-id")

    def __str__(self) -> str:
        code = f" {self.code}" if self.code else ""
        rid = f" [request {self.request_id}]" if self.request_id else ""
        return f"{self.status_code}{code}: {self.message}{rid}"


class BadRequestError(APIStatusError):
    """400"""


class AuthenticationError(APIStatusError):
    """401: a bearer token is required (pass ``token=`` or set ``SKILLMATCH_TOKEN``)."""


class PermissionDeniedError(APIStatusError):
    """403"""


class NotFoundError(APIStatusError):
    """404"""


class ConflictError(APIStatusError):
    """409 (e.g. ``artifact_corrupted``, or an idempotency key reused with other params)."""


class PayloadTooLargeError(APIStatusError):
    """413: the request body is over the server's limit."""


class UnprocessableEntityError(APIStatusError):
    """422: the request is well-formed JSON but not valid."""


class SpecError(UnprocessableEntityError):
    """422 ``spec_error``: the task's reward spec does not parse or type-check.

    ``span`` is the pair of 0-based character offsets ``(start, end)`` into the expression,
    ``location`` the JSON path of the expression inside the task (e.g.
    ``"waypoints[1].reward"``), ``spec_code`` the spec language's error kind (``syntax``,
    ``unknown_name``, ...).
    """

    span: tuple[int, int] | None
    location: str | None
    spec_code: str | None

    def __init__(self, message: str, *, response: httpx.Response, body: Any) -> None:
        super().__init__(message, response=response, body=body)
        d = self.detail if isinstance(self.detail, dict) else {}
        span = d.get("span")
        self.span = (
            (int(span[0]), int(span[1]))
            if isinstance(span, list | tuple) and len(span) == 2
            else None
        )
        loc = d.get("location")
        self.location = loc if isinstance(loc, str) else None
        sc = d.get("code")
        self.spec_code = sc if isinstance(sc, str) else None

    def render(self, source: str) -> str:
        """The message, then ``source`` with a caret line under the span (for terminals)."""
        if self.span is None:
            return self.message
        start, end = self.span
        line_start = source.rfind("\n", 0, start) + 1
        line_end = source.find("\n", start)
        line = source[line_start:] if line_end == -1 else source[line_start:line_end]
        width = max(1, min(end, line_start + len(line)) - start)
        return f"{self.message}\n  {line}\n  {' ' * (start - line_start)}{'^' * width}"


class RateLimitError(APIStatusError):
    """429"""


class InternalServerError(APIStatusError):
    """5xx"""


class WaitTimeoutError(SkillmatchError, TimeoutError):
    """``jobs.wait(timeout=...)`` ran out of time; the job itself goes on."""

    def __init__(self, message: str, *, job: Any = None) -> None:
        super().__init__(message)
        self.job = job


_BY_STATUS: dict[int, type[APIStatusError]] = {
    400: BadRequestError,
    401: AuthenticationError,
    403: PermissionDeniedError,
    404: NotFoundError,
    409: ConflictError,
    413: PayloadTooLargeError,
    422: UnprocessableEntityError,
    429: RateLimitError,
}


def status_error(response: httpx.Response) -> APIStatusError:
    """The exception for an error response (its body already read)."""
    try:
        body: Any = response.json()
    except ValueError:
        body = response.text or None
    err = body.get("error") if isinstance(body, dict) else None
    message = err.get("message") if isinstance(err, dict) else None
    if not isinstance(message, str) or not message:
        message = (
            (body if isinstance(body, str) and body else None)
            or response.reason_phrase
            or f"HTTP {response.status_code}"
        )
    cls: type[APIStatusError]
    if response.status_code == 422 and isinstance(err, dict) and err.get("code") == "spec_error":
        cls = SpecError
    elif response.status_code >= 500:
        cls = InternalServerError
    else:
        cls = _BY_STATUS.get(response.status_code, APIStatusError)
    return cls(message, response=response, body=body)
