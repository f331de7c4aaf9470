"""What the sync and async clients share: configuration, headers, the retry policy."""

from __future__ import annotations

import email.utils
import logging
import os
import random
import time
from collections.abc import Mapping
from typing import Any, Self, TypeVar
from urllib.parse import quote

import httpx
from pydantic import BaseModel, ValidationError

from skillmatch_client._exceptions import APIResponseValidationError
from skillmatch_client._version import __version__

log = logging.getLogger("skillmatch_client")

M = TypeVar("M", bound=BaseModel)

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


class BaseClient:
    """Configuration and policy; subclasses own the transport (sync or async httpx)."""

    initial_retry_delay: float = INITIAL_RETRY_DELAY
    max_retry_delay: float = MAX_RETRY_DELAY
    _owns_http: bool  # whether close() closes the httpx client

    def __init__(self, *, base_url: str | httpx.URL | None, token: str | None,
                 timeout: Timeout | NotGiven, max_retries: int,
                 default_headers: Mapping[str, str] | None) -> None:
        if max_retries < 0:
            raise ValueError("max_retries must be >= 0")
        self.base_url = resolve_url(base_url)
        self.token = resolve_token(token)
        self.timeout: httpx.Timeout = DEFAULT_TIMEOUT if isinstance(timeout, NotGiven) \
            else as_timeout(timeout)
        self.max_retries = max_retries
        self._default_headers = dict(default_headers or {})

    # --- requests --------------------------------------------------------------------------

    def _url(self, p: str) -> str:
        return self.base_url + p

    def _headers(self, extra: Mapping[str, str] | None) -> dict[str, str]:
        h = {"Accept": "application/json",
             "User-Agent": f"skillmatch-client/{__version__} httpx/{httpx.__version__}"}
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

    def with_options(self, *, timeout: Timeout | NotGiven = NOT_GIVEN,
                     max_retries: int | None = None, token: str | None = None) -> Self:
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
        delay = min(self.initial_retry_delay * 2.0 ** retries_done, self.max_retry_delay)
        return delay * (1.0 - 0.25 * random.random())  # noqa: S311 - jitter, not crypto

    def _log_retry(self, request: httpx.Request, why: str, delay: float, retries_done: int,
                   max_retries: int) -> None:
        log.info("retrying %s %s in %.2f s (%s; retry %d of %d)", request.method, request.url,
                 delay, why, retries_done + 1, max_retries)

    # --- responses -------------------------------------------------------------------------

    @staticmethod
    def _parse(response: httpx.Response, model: type[M]) -> M:
        try:
            body = response.json()
        except ValueError as e:
            raise APIResponseValidationError(f"response is not JSON: {e}", response=response,
                                             body=response.text) from None
        try:
            return model.model_validate(body)
        except ValidationError as e:
            raise APIResponseValidationError(
                f"response does not match {model.__name__}: {e}", response=response,
                body=body) from None

    @staticmethod
    def _validate(obj: Any, model: type[M], response: httpx.Response) -> M:
        try:
            return model.model_validate(obj)
        except ValidationError as e:
            raise APIResponseValidationError(
                f"response does not match {model.__name__}: {e}", response=response,
                body=obj) from None

    def _page_body(self, response: httpx.Response, model: type[M]
                   ) -> tuple[list[M], str | None]:
        body = self._json(response)
        if not isinstance(body, dict) or not isinstance(body.get("items"), list):
            raise APIResponseValidationError("response is not a page ({items, next_cursor})",
                                             response=response, body=body)
        items = [self._validate(x, model, response) for x in body["items"]]
        cursor = body.get("next_cursor")
        return items, cursor if isinstance(cursor, str) and cursor else None

    @staticmethod
    def _json(response: httpx.Response) -> Any:
        try:
            return response.json()
        except ValueError as e:
            raise APIResponseValidationError(f"response is not JSON: {e}", response=response,
                                             body=response.text) from None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(base_url={self.base_url!r}, " \
               f"token={'***' if self.token else None}, max_retries={self.max_retries})"
