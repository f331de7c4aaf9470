"""``Client`` (sync) and ``AsyncClient``: the transport with retries, and the resources."""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable, Mapping
from types import TracebackType
from typing import Any, TypeVar

import anyio
import httpx

from skillmatch_client._base import (
    DEFAULT_MAX_RETRIES,
    NOT_GIVEN,
    RETRY_COUNT_HEADER,
    BaseClient,
    NotGiven,
    Timeout,
)
from skillmatch_client._exceptions import APIConnectionError, APITimeoutError, status_error
from skillmatch_client.resources.jobs import AsyncJobs, Jobs
from skillmatch_client.resources.libraries import AsyncLibraries, Libraries
from skillmatch_client.resources.selections import AsyncSelections, Selections
from skillmatch_client.tasks import TaskLike
from skillmatch_client.types import Selection

__all__ = ["Client", "AsyncClient"]

C = TypeVar("C", bound="Client")
AC = TypeVar("AC", bound="AsyncClient")


def _http_timeout(http_client: httpx.Client | httpx.AsyncClient | None,
                  timeout: Timeout | NotGiven) -> Timeout | NotGiven:
    """A custom httpx client's own timeout wins when ``timeout`` was not passed."""
    if isinstance(timeout, NotGiven) and http_client is not None \
            and http_client.timeout != httpx.Timeout(5.0):
        return http_client.timeout
    return timeout


class Client(BaseClient):
    """Synchronous client of the skillmatch HTTP API.

    ``base_url`` defaults to ``$SKILLMATCH_URL`` (else ``http://127.0.0.1:8000``), ``token`` to
    ``$SKILLMATCH_TOKEN``. ``timeout`` is seconds or an ``httpx.Timeout`` (every method also
    takes ``timeout=``); ``max_retries`` bounds the retries of connection errors, timeouts,
    408/409/429 and 5xx. Pass ``http_client`` to use your own ``httpx.Client`` (proxies,
    transports, certificates); it is not closed by :meth:`close`.
    """

    libraries: Libraries
    jobs: Jobs
    selections: Selections

    def __init__(self, base_url: str | httpx.URL | None = None, token: str | None = None, *,
                 timeout: Timeout | NotGiven = NOT_GIVEN,
                 max_retries: int = DEFAULT_MAX_RETRIES,
                 http_client: httpx.Client | None = None,
                 default_headers: Mapping[str, str] | None = None) -> None:
        super().__init__(base_url=base_url, token=token,
                         timeout=_http_timeout(http_client, timeout), max_retries=max_retries,
                         default_headers=default_headers)
        self._owns_http = http_client is None
        self._http = http_client if http_client is not None else httpx.Client()
        self._sleep: Callable[[float], None] = time.sleep
        self._attach_resources()

    # --- the one request loop --------------------------------------------------------------

    def request(self, method: str, path: str, *, params: Mapping[str, Any] | None = None,
                json: Any = None, headers: Mapping[str, str] | None = None,
                timeout: Timeout | NotGiven = NOT_GIVEN,
                max_retries: int | None = None) -> httpx.Response:
        """Send one API request (with retries); the response of a 2xx/3xx, else raise."""
        retries = self.max_retries if max_retries is None else max_retries
        hdrs = self._headers(headers)
        to = self._timeout(timeout)
        done = 0
        while True:
            if done:
                hdrs[RETRY_COUNT_HEADER] = str(done)
            request = self._http.build_request(method, self._url(path),
                                               params=self._clean_params(params), json=json,
                                               headers=hdrs, timeout=to)
            try:
                response = self._http.send(request)
            except httpx.TimeoutException as e:
                if done < retries:
                    self._backoff(request, "timeout", done, retries, None)
                    done += 1
                    continue
                raise APITimeoutError(f"request timed out: {method} {request.url}",
                                      request=request) from e
            except httpx.TransportError as e:
                if done < retries:
                    self._backoff(request, type(e).__name__, done, retries, None)
                    done += 1
                    continue
                raise APIConnectionError(f"connection error: {e or type(e).__name__} "
                                         f"({method} {request.url})", request=request) from e
            if response.status_code < 400:
                return response
            if done < retries and self._should_retry(response):
                response.close()
                self._backoff(request, f"status {response.status_code}", done, retries,
                              response)
                done += 1
                continue
            raise status_error(response)

    def _backoff(self, request: httpx.Request, why: str, done: int, retries: int,
                 response: httpx.Response | None) -> None:
        delay = self._retry_delay(done, response)
        self._log_retry(request, why, delay, done, retries)
        self._sleep(delay)

    # --- top-level operations --------------------------------------------------------------

    def select(self, library: str, task: TaskLike, method: str = "cem", *,
               metric: str | None = None, variant: str | None = None, seed: int | None = None,
               sampling: Mapping[str, Any] | None = None,
               budget: Mapping[str, Any] | None = None,
               timeout: Timeout | NotGiven = NOT_GIVEN) -> Selection:
        """Select the skill (or one skill per waypoint) whose intrinsic reward best matches
        ``task``. ``library`` is ``name`` (latest), ``name@3`` or ``name:alias``."""
        return self.selections.create(library=library, task=task, method=method,
                                      metric=metric, variant=variant, seed=seed,
                                      sampling=sampling, budget=budget, timeout=timeout)

    def health(self, *, timeout: Timeout | NotGiven = NOT_GIVEN) -> dict[str, Any]:
        """``GET /healthz`` (``{"status": "ok", "version": ...}``)."""
        body = self._json(self.request("GET", "/healthz", timeout=timeout))
        return body if isinstance(body, dict) else {"status": body}

    # --- lifecycle -------------------------------------------------------------------------

    def _attach_resources(self) -> None:
        self.libraries, self.jobs, self.selections = Libraries(self), Jobs(self), Selections(self)

    def close(self) -> None:
        if self._owns_http:
            self._http.close()

    def __enter__(self: C) -> C:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class AsyncClient(BaseClient):
    """Asynchronous client: the same surface as :class:`Client`, every call awaitable;
    ``list()`` methods return a paginator you ``await`` (first page) or ``async for`` over
    (every item)."""

    libraries: AsyncLibraries
    jobs: AsyncJobs
    selections: AsyncSelections

    def __init__(self, base_url: str | httpx.URL | None = None, token: str | None = None, *,
                 timeout: Timeout | NotGiven = NOT_GIVEN,
                 max_retries: int = DEFAULT_MAX_RETRIES,
                 http_client: httpx.AsyncClient | None = None,
                 default_headers: Mapping[str, str] | None = None) -> None:
        super().__init__(base_url=base_url, token=token,
                         timeout=_http_timeout(http_client, timeout), max_retries=max_retries,
                         default_headers=default_headers)
        self._owns_http = http_client is None
        self._http = http_client if http_client is not None else httpx.AsyncClient()
        self._sleep: Callable[[float], Awaitable[None]] = anyio.sleep
        self._attach_resources()

    async def request(self, method: str, path: str, *, params: Mapping[str, Any] | None = None,
                      json: Any = None, headers: Mapping[str, str] | None = None,
                      timeout: Timeout | NotGiven = NOT_GIVEN,
                      max_retries: int | None = None) -> httpx.Response:
        retries = self.max_retries if max_retries is None else max_retries
        hdrs = self._headers(headers)
        to = self._timeout(timeout)
        done = 0
        while True:
            if done:
                hdrs[RETRY_COUNT_HEADER] = str(done)
            request = self._http.build_request(method, self._url(path),
                                               params=self._clean_params(params), json=json,
                                               headers=hdrs, timeout=to)
            try:
                response = await self._http.send(request)
            except httpx.TimeoutException as e:
                if done < retries:
                    await self._backoff(request, "timeout", done, retries, None)
                    done += 1
                    continue
                raise APITimeoutError(f"request timed out: {method} {request.url}",
                                      request=request) from e
            except httpx.TransportError as e:
                if done < retries:
                    await self._backoff(request, type(e).__name__, done, retries, None)
                    done += 1
                    continue
                raise APIConnectionError(f"connection error: {e or type(e).__name__} "
                                         f"({method} {request.url})", request=request) from e
            if response.status_code < 400:
                return response
            if done < retries and self._should_retry(response):
                await response.aclose()
                await self._backoff(request, f"status {response.status_code}", done, retries,
                                    response)
                done += 1
                continue
            raise status_error(response)

    async def _backoff(self, request: httpx.Request, why: str, done: int, retries: int,
                       response: httpx.Response | None) -> None:
        delay = self._retry_delay(done, response)
        self._log_retry(request, why, delay, done, retries)
        await self._sleep(delay)

    async def select(self, library: str, task: TaskLike, method: str = "cem", *,
                     metric: str | None = None, variant: str | None = None,
                     seed: int | None = None, sampling: Mapping[str, Any] | None = None,
                     budget: Mapping[str, Any] | None = None,
                     timeout: Timeout | NotGiven = NOT_GIVEN) -> Selection:
        return await self.selections.create(library=library, task=task, method=method,
                                            metric=metric, variant=variant, seed=seed,
                                            sampling=sampling, budget=budget, timeout=timeout)

    async def health(self, *, timeout: Timeout | NotGiven = NOT_GIVEN) -> dict[str, Any]:
        body = self._json(await self.request("GET", "/healthz", timeout=timeout))
        return body if isinstance(body, dict) else {"status": body}

    def _attach_resources(self) -> None:
        self.libraries = AsyncLibraries(self)
        self.jobs = AsyncJobs(self)
        self.selections = AsyncSelections(self)

    async def close(self) -> None:
        if self._owns_http:
            await self._http.aclose()

    async def __aenter__(self: AC) -> AC:
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None,
                        exc: BaseException | None, tb: TracebackType | None) -> None:
        await self.close()
