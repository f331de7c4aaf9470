"""``Client`` (sync) and ``AsyncClient``: the transport with retries, and the resources."""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable, Mapping
from types import TracebackType
from typing import Any, TypeVar

import anyio
import httpx

from skillmatch_client._base import NOT_GIVEN, Attempts, BaseClient, NotGiven, Timeout
from skillmatch_client.resources.jobs import AsyncJobs, Jobs
from skillmatch_client.resources.libraries import AsyncLibraries, Libraries
from skillmatch_client.resources.selections import AsyncSelections, Selections
from skillmatch_client.tasks import TaskLike
from skillmatch_client.types import Selection

__all__ = ["Client", "AsyncClient"]

C = TypeVar("C", bound="Client")
AC = TypeVar("AC", bound="AsyncClient")


class Client(BaseClient[httpx.Client]):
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

    _http_class = httpx.Client
    _default_sleep = staticmethod(time.sleep)
    _sleep: Callable[[float], None]

    # --- the one request loop --------------------------------------------------------------

    def request(
        self,
        method: str,
        path: str,
        *,
        params: Mapping[str, Any] | None = None,
        json: Any = None,
        content: Any = None,
        headers: Mapping[str, str] | None = None,
        timeout: Timeout | NotGiven = NOT_GIVEN,
        max_retries: int | None = None,
    ) -> httpx.Response:
        """Send one API request (with retries); the response of a 2xx/3xx, else raise.
        ``params`` is the query (None values dropped); ``content`` a raw body instead of
        ``json`` (re-iterable: each retry sends it again); ``timeout`` and ``max_retries`` are
        this call's instead of the client's."""
        attempts = self._attempts(
            method,
            path,
            params=params,
            json=json,
            headers=headers,
            timeout=timeout,
            max_retries=max_retries,
            content=content,
        )
        return self._send(attempts)

    def _send(self, attempts: Attempts) -> httpx.Response:
        while True:
            request = attempts.build(self._http)
            try:
                response = self._http.send(request)
            except httpx.TransportError as e:
                self._sleep(attempts.after_error(request, e))
                continue
            delay = attempts.after_response(request, response)
            if delay is None:
                return response
            response.close()
            self._sleep(delay)

    # --- top-level operations --------------------------------------------------------------

    def select(
        self,
        library: str,
        task: TaskLike,
        method: str = "cem",
        *,
        metric: str | None = None,
        variant: str | None = None,
        seed: int | None = None,
        sampling: Mapping[str, Any] | None = None,
        budget: Mapping[str, Any] | None = None,
        scene: str | None = None,
        timeout: Timeout | NotGiven = NOT_GIVEN,
    ) -> Selection:
        """Select the skill (or one skill per waypoint) whose intrinsic reward best matches
        ``task``. ``library`` is ``name`` (latest), ``name@3`` or ``name:alias``."""
        return self.selections.create(
            library=library,
            task=task,
            method=method,
            metric=metric,
            variant=variant,
            seed=seed,
            sampling=sampling,
            budget=budget,
            scene=scene,
            timeout=timeout,
        )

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

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class AsyncClient(BaseClient[httpx.AsyncClient]):
    """Asynchronous client: the same surface as :class:`Client`, every call awaitable;
    ``list()`` methods return a paginator you ``await`` (first page) or ``async for`` over
    (every item)."""

    libraries: AsyncLibraries
    jobs: AsyncJobs
    selections: AsyncSelections

    _http_class = httpx.AsyncClient
    _default_sleep = staticmethod(anyio.sleep)
    _sleep: Callable[[float], Awaitable[None]]

    async def request(
        self,
        method: str,
        path: str,
        *,
        params: Mapping[str, Any] | None = None,
        json: Any = None,
        content: Any = None,
        headers: Mapping[str, str] | None = None,
        timeout: Timeout | NotGiven = NOT_GIVEN,
        max_retries: int | None = None,
    ) -> httpx.Response:
        attempts = self._attempts(
            method,
            path,
            params=params,
            json=json,
            headers=headers,
            timeout=timeout,
            max_retries=max_retries,
            content=content,
        )
        return await self._send(attempts)

    async def _send(self, attempts: Attempts) -> httpx.Response:
        while True:
            request = attempts.build(self._http)
            try:
                response = await self._http.send(request)
            except httpx.TransportError as e:
                await self._sleep(attempts.after_error(request, e))
                continue
            delay = attempts.after_response(request, response)
            if delay is None:
                return response
            await response.aclose()
            await self._sleep(delay)

    async def select(
        self,
        library: str,
        task: TaskLike,
        method: str = "cem",
        *,
        metric: str | None = None,
        variant: str | None = None,
        seed: int | None = None,
        sampling: Mapping[str, Any] | None = None,
        budget: Mapping[str, Any] | None = None,
        scene: str | None = None,
        timeout: Timeout | NotGiven = NOT_GIVEN,
    ) -> Selection:
        return await self.selections.create(
            library=library,
            task=task,
            method=method,
            metric=metric,
            variant=variant,
            seed=seed,
            sampling=sampling,
            budget=budget,
            scene=scene,
            timeout=timeout,
        )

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

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()
