"""What the sync and async clients share: configuration, headers, the retry policy."""

from __future__ import annotations

import email.utils
import logging
import os
import random
import time
from collections.abc import Callable, Mapping
from typing import Any, Generic, Self, TypedDict, TypeVar
from urllib.parse import quote

import httpx
from pydantic import BaseModel, ValidationError

from skillmatch_client._exceptions import (
    APIConnectionError,
    APIResponseValidationError,
    APITimeoutError,
    status_error,
)
from skillmatch_client._version import __version__

log = logging.getLogger("skillmatch_client")

M = TypeVar("M", bound=BaseModel)
HttpT = TypeVar("HttpT", httpx.Client, httpx.AsyncClient)

ENV_URL = "SKILLMATCH_URL"
ENV_TOKEN = "SKILLMATCH_TOKEN"
DEFAULT_URL = "http://127.0.0.1:8000"
DEFAULT_TIMEOUT = httpx.Timeout(60.0, connect=5.0)
DEFAULT_MAX_RETRIES = 2
INITIAL_RETRY_DELAY = 0.5
MAX_RETRY_DELAY = 8.0
MAX_RETRY_AFTER = 60.0
RETRY_STATUSES = frozenset({408, 409, 429})
#: 409 codes that describe a permanent state, not a race: retrying cannot help.
PERMANENT_CONFLICTS = frozenset({"artifact_corrupted", "job_finished"})
RETRY_COUNT_HEADER = "X-Skillmatch-Retry-Count"
IDEMPOTENCY_HEADER = "Idempotency-Key"


class NotGiven:
    """Sentinel for "argument not passed" where ``None`` has a meaning (no timeout)."""

    _instance: NotGiven | None = None

    def __new__(cls) -> NotGiven:
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __bool__(self) -> bool:
        return False

    def __repr__(self) -> str:
        return "NOT_GIVEN"


NOT_GIVEN = NotGiven()
Timeout = float | httpx.Timeout | None


class RequestOptions(TypedDict, total=False):
    """The keywords of ``Client.request`` after the method and the path (``AsyncClient``'s
    alike); what a resource hands its client's request loop."""

    params: Mapping[str, Any] | None
    json: Any
    content: Any
    headers: Mapping[str, str] | None
    timeout: Timeout | NotGiven
    max_retries: int | None


class SendArgs(TypedDict):
    """What every attempt of one request sends (keywords of ``httpx.Client.build_request``)."""

    params: dict[str, Any] | None
    json: Any
    content: Any  # a raw body (an upload), sent again by each attempt
    headers: dict[str, str]
    timeout: httpx.Timeout


def path(*segments: str | int) -> str:
    """``/a/b`` from segments, each percent-quoted (a name cannot escape its segment)."""
    return "".join("/" + quote(str(s), safe="") for s in segments)


def resolve_url(base_url: str | httpx.URL | None) -> str:
    url = str(base_url or os.environ.get(ENV_URL) or DEFAULT_URL).strip()
    if "://" not in url:
        url = "http://" + url
    return url.rstrip("/")


def resolve_token(token: str | None) -> str | None:
    return token if token is not None else (os.environ.get(ENV_TOKEN) or None)


def as_timeout(value: Timeout) -> httpx.Timeout:
    return value if isinstance(value, httpx.Timeout) else httpx.Timeout(value)


def parse_retry_after(headers: httpx.Headers) -> float | None:
    """Seconds from ``Retry-After-Ms`` or ``Retry-After`` (seconds or an HTTP date)."""
    ms = headers.get("retry-after-ms")
    if ms is not None:
        try:
            return float(ms) / 1000.0
        except ValueError:
            pass
    value = headers.get("retry-after")
    if value is None:
        return None
    try:
        return float(value)
    except ValueError:
        pass
    parsed = email.utils.parsedate_tz(value)
    if parsed is None:
        return None
    return float(email.utils.mktime_tz(parsed) - time.time())


def error_code(response: httpx.Response) -> str | None:
    try:
        body = response.json()
    except ValueError:
        return None
    err = body.get("error") if isinstance(body, dict) else None
    code = err.get("code") if isinstance(err, dict) else None
    return code if isinstance(code, str) else None


class BaseClient(Generic[HttpT]):
    """Configuration and policy; subclasses own the transport (a sync or async httpx client)
    and drive the request loop."""

    initial_retry_delay: float = INITIAL_RETRY_DELAY
    max_retry_delay: float = MAX_RETRY_DELAY
    _http_class: type[HttpT]  # made when no http_client is passed
    _default_sleep: Callable[[float], Any]  # time.sleep, or anyio.sleep for the async client
    _http: HttpT
    _owns_http: bool  # whether close() closes the httpx client

    def __init__(
        self,
        base_url: str | httpx.URL | None = None,
        token: str | None = None,
        *,
        timeout: Timeout | NotGiven = NOT_GIVEN,
        max_retries: int = DEFAULT_MAX_RETRIES,
        http_client: HttpT | None = None,
        default_headers: Mapping[str, str] | None = None,
    ) -> None:
        if max_retries < 0:
            raise ValueError("max_retries must be >= 0")
        self.base_url = resolve_url(base_url)
        self.token = resolve_token(token)
        if (
            isinstance(timeout, NotGiven)
            and http_client is not None
            and http_client.timeout != httpx.Timeout(5.0)
        ):
            timeout = http_client.timeout  # a custom httpx client's own timeout wins
        self.timeout: httpx.Timeout = (
            DEFAULT_TIMEOUT if isinstance(timeout, NotGiven) else as_timeout(timeout)
        )
        self.max_retries = max_retries
        self._default_headers = dict(default_headers or {})
        self._owns_http = http_client is None
        self._http = http_client if http_client is not None else self._http_class()
        #: How the client waits between retries and polls; an instance attribute, so a test
        #: (or a caller) can replace it on one client (``client._sleep = fake``).
        self._sleep = self._default_sleep
        self._attach_resources()

    # --- requests --------------------------------------------------------------------------

    def _url(self, p: str) -> str:
        return self.base_url + p

    def _headers(self, extra: Mapping[str, str] | None) -> dict[str, str]:
        h = {
            "Accept": "application/json",
            "User-Agent": f"skillmatch-client/{__version__} httpx/{httpx.__version__}",
        }
        if self.token:
            h["Authorization"] = f"Bearer {self.token}"
        h.update(self._default_headers)
        if extra:
            h.update(extra)
        return h

    def _timeout(self, timeout: Timeout | NotGiven) -> httpx.Timeout:
        return self.timeout if isinstance(timeout, NotGiven) else as_timeout(timeout)

    # --- copies ----------------------------------------------------------------------------

    def _attach_resources(self) -> None:
        """Bind the resource namespaces (libraries, jobs, selections) to this client."""
        raise NotImplementedError

    def with_options(
        self,
        *,
        timeout: Timeout | NotGiven = NOT_GIVEN,
        max_retries: int | None = None,
        token: str | None = None,
    ) -> Self:
        """A copy with other defaults, sharing this client's connection pool."""
        new = type(self).__new__(type(self))
        new.__dict__.update(self.__dict__)
        if not isinstance(timeout, NotGiven):
            new.timeout = self._timeout(timeout)
        if max_retries is not None:
            new.max_retries = max_retries
        if token is not None:
            new.token = token
        new._owns_http = False  # the pool belongs to the original
        new._attach_resources()
        return new

    @staticmethod
    def _clean_params(params: Mapping[str, Any] | None) -> dict[str, Any] | None:
        if not params:
            return None
        return {k: v for k, v in params.items() if v is not None}

    # --- retry policy ----------------------------------------------------------------------

    def _should_retry(self, response: httpx.Response) -> bool:
        forced = response.headers.get("x-should-retry")
        if forced == "true":
            return True
        if forced == "false":
            return False
        status = response.status_code
        if status == 409:
            return error_code(response) not in PERMANENT_CONFLICTS
        return status in RETRY_STATUSES or status >= 500

    def _retry_delay(self, retries_done: int, response: httpx.Response | None) -> float:
        """Seconds to wait before retry number ``retries_done + 1``: the server's
        ``Retry-After`` when it gives a sane one, else exponential backoff with jitter."""
        if response is not None:
            after = parse_retry_after(response.headers)
            if after is not None and 0 <= after <= MAX_RETRY_AFTER:
                return after
        delay = min(self.initial_retry_delay * 2.0**retries_done, self.max_retry_delay)
        return delay * (1.0 - 0.25 * random.random())  # noqa: S311 - jitter, not crypto

    def _log_retry(
        self, request: httpx.Request, why: str, delay: float, retries_done: int, max_retries: int
    ) -> None:
        log.info(
            "retrying %s %s in %.2f s (%s; retry %d of %d)",
            request.method,
            request.url,
            delay,
            why,
            retries_done + 1,
            max_retries,
        )

    def _attempts(
        self,
        method: str,
        p: str,
        *,
        params: Mapping[str, Any] | None,
        json: Any,
        headers: Mapping[str, str] | None,
        timeout: Timeout | NotGiven,
        max_retries: int | None,
        content: Any = None,
    ) -> Attempts:
        """The attempts of one :meth:`request` (its arguments, resolved)."""
        args: SendArgs = {
            "params": self._clean_params(params),
            "json": json,
            "content": content,
            "headers": self._headers(headers),
            "timeout": self._timeout(timeout),
        }
        return Attempts(self, method, self._url(p), args, max_retries)

    # --- responses -------------------------------------------------------------------------

    @classmethod
    def _parse(cls, response: httpx.Response, model: type[M]) -> M:
        return cls._validate(cls._json(response), model, response)

    @staticmethod
    def _validate(obj: Any, model: type[M], response: httpx.Response) -> M:
        try:
            return model.model_validate(obj)
        except ValidationError as e:
            raise APIResponseValidationError(
                f"response does not match {model.__name__}: {e}", response=response, body=obj
            ) from None

    def _page_body(self, response: httpx.Response, model: type[M]) -> tuple[list[M], str | None]:
        body, items = self._page_items(response, model, "a page ({items, next_cursor})")
        cursor = body.get("next_cursor")
        return items, cursor if isinstance(cursor, str) and cursor else None

    def _page_items(
        self, response: httpx.Response, model: type[M], what: str
    ) -> tuple[dict[str, Any], list[M]]:
        """The JSON object of a page and its ``items``, each validated as ``model``."""
        body = self._json(response)
        if not isinstance(body, dict) or not isinstance(body.get("items"), list):
            raise APIResponseValidationError(
                f"response is not {what}", response=response, body=body
            )
        return body, [self._validate(x, model, response) for x in body["items"]]

    @staticmethod
    def _json(response: httpx.Response) -> Any:
        try:
            return response.json()
        except ValueError as e:
            raise APIResponseValidationError(
                f"response is not JSON: {e}", response=response, body=response.text
            ) from None

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(base_url={self.base_url!r}, "
            f"token={'***' if self.token else None}, max_retries={self.max_retries})"
        )


class Attempts:
    """The retry policy of one request, without I/O: the sync and async request loops send,
    close and sleep; after each attempt this says what comes next.

    Per attempt: send :meth:`build`'s request, then call :meth:`after_error` (in the
    ``except`` block of an ``httpx.TransportError``) or :meth:`after_response`. Each returns
    the seconds to sleep before the next attempt (the retry is logged), or raises the SDK's
    exception once the retries are spent or the error is not retryable; ``after_response``
    returns None when the response is the answer (below 400). Close a response before retrying.
    """

    def __init__(
        self,
        client: BaseClient[Any],
        method: str,
        url: str,
        args: SendArgs,
        max_retries: int | None,
    ) -> None:
        self._client = client
        self._method, self._url, self._args = method, url, args
        self.max_retries = client.max_retries if max_retries is None else max_retries
        self.retries_done = 0

    def build(self, http: httpx.Client | httpx.AsyncClient) -> httpx.Request:
        """The request of the next attempt (a retry carries its number in a header)."""
        if self.retries_done:
            self._args["headers"][RETRY_COUNT_HEADER] = str(self.retries_done)
        return http.build_request(self._method, self._url, **self._args)

    def after_error(self, request: httpx.Request, error: httpx.TransportError) -> float:
        timed_out = isinstance(error, httpx.TimeoutException)
        if self.retries_done < self.max_retries:
            return self._retry(request, "timeout" if timed_out else type(error).__name__, None)
        if timed_out:
            raise APITimeoutError(
                f"request timed out: {self._method} {request.url}", request=request
            ) from error
        raise APIConnectionError(
            f"connection error: {error or type(error).__name__} ({self._method} {request.url})",
            request=request,
        ) from error

    def after_response(self, request: httpx.Request, response: httpx.Response) -> float | None:
        if response.status_code < 400:
            return None
        if self.retries_done < self.max_retries and self._client._should_retry(response):
            return self._retry(request, f"status {response.status_code}", response)
        raise status_error(response)

    def _retry(self, request: httpx.Request, why: str, response: httpx.Response | None) -> float:
        delay = self._client._retry_delay(self.retries_done, response)
        self._client._log_retry(request, why, delay, self.retries_done, self.max_retries)
        self.retries_done += 1
        return delay
