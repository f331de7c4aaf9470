"""Base classes of the resources: typed GET/POST/... helpers over the client's request loop.

A sync resource and its async twin describe their requests alike (module-level body builders,
a :class:`Listing` for a paged GET); only sending them differs.

A resource knows its client only by what it uses of it (:class:`SyncTransport`,
:class:`AsyncTransport`): ``Client`` and ``AsyncClient`` are those, and they make their
resources, so the resources never import the clients.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any, Generic, Protocol, TypeVar, Unpack

import httpx
from pydantic import BaseModel

from skillmatch_client._base import NOT_GIVEN, NotGiven, RequestOptions, Timeout
from skillmatch_client._pagination import AsyncPage, AsyncPaginator, SyncPage

M = TypeVar("M", bound=BaseModel)
#: The ``timeout=`` of a request: seconds, an ``httpx.Timeout``, None (none), or the client's.
T = Timeout | NotGiven


class ResponseReader(Protocol):
    """How a client reads a response (``BaseClient``'s): one model, a page's items."""

    def _parse(self, response: httpx.Response, model: type[M]) -> M: ...

    def _page_body(
        self, response: httpx.Response, model: type[M]
    ) -> tuple[list[M], str | None]: ...

    def _page_items(
        self, response: httpx.Response, model: type[M], what: str
    ) -> tuple[dict[str, Any], list[M]]: ...


class SyncTransport(ResponseReader, Protocol):
    """What a sync resource needs of its client (a ``Client``): the request loop, and how it
    waits between polls."""

    _sleep: Callable[[float], None]

    def request(
        self, method: str, path: str, **options: Unpack[RequestOptions]
    ) -> httpx.Response: ...


class AsyncTransport(ResponseReader, Protocol):
    """What an async resource needs of its client (an ``AsyncClient``): the request loop, and
    how it waits between polls."""

    _sleep: Callable[[float], Awaitable[None]]

    async def request(
        self, method: str, path: str, **options: Unpack[RequestOptions]
    ) -> httpx.Response: ...


@dataclass(frozen=True)
class Listing(Generic[M]):
    """One GET of a paged collection (``params`` is its query, in order; None values are
    dropped); :meth:`next` is the GET of the page after."""

    path: str
    model: type[M]
    params: Mapping[str, Any]
    timeout: T = NOT_GIVEN
    cursor: str = "cursor"  # the query parameter that asks for the next page

    def next(self, cursor: str) -> Listing[M]:
        return replace(self, params={**self.params, self.cursor: cursor})

    def read(self, client: ResponseReader, response: httpx.Response) -> tuple[list[M], str | None]:
        """The page's items and the cursor of the next page (None on the last one)."""
        return client._page_body(response, self.model)


class SyncResource:
    def __init__(self, client: SyncTransport) -> None:
        self._client = client

    def _call(self, method: str, path: str, model: type[M], **options: Unpack[RequestOptions]) -> M:
        """One request (``options`` as :meth:`Client.request`'s), its body read as ``model``."""
        return self._client._parse(self._client.request(method, path, **options), model)

    def _page(self, listing: Listing[M]) -> SyncPage[M]:
        r = self._client.request(
            "GET", listing.path, params=listing.params, timeout=listing.timeout
        )
        items, cursor = listing.read(self._client, r)
        return SyncPage(items, cursor, lambda c: self._page(listing.next(c)))


class AsyncResource:
    def __init__(self, client: AsyncTransport) -> None:
        self._client = client

    async def _call(
        self, method: str, path: str, model: type[M], **options: Unpack[RequestOptions]
    ) -> M:
        response = await self._client.request(method, path, **options)
        return self._client._parse(response, model)

    def _page(self, listing: Listing[M]) -> AsyncPaginator[M]:
        return AsyncPaginator(lambda: self._fetch(listing))

    async def _fetch(self, listing: Listing[M]) -> AsyncPage[M]:
        r = await self._client.request(
            "GET", listing.path, params=listing.params, timeout=listing.timeout
        )
        items, cursor = listing.read(self._client, r)
        return AsyncPage(items, cursor, lambda c: self._fetch(listing.next(c)))
