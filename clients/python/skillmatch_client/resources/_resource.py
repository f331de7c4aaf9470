"""Base classes of the resources: typed GET/POST/... helpers over the client's request loop.

A sync resource and its async twin describe their requests alike (module-level builders, a
:class:`Listing` for a paged GET); only sending them differs.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Generic, TypedDict, TypeVar, Unpack

import httpx
from pydantic import BaseModel

from skillmatch_client._base import (
    NOT_GIVEN,
    BaseClient,
    NotGiven,
    RequestOptions,
    Timeout,
    check_options,
)
from skillmatch_client._pagination import AsyncPage, AsyncPaginator, SyncPage

if TYPE_CHECKING:
    from skillmatch_client._client import AsyncClient, Client

M = TypeVar("M", bound=BaseModel)
#: The ``timeout=`` of a request: seconds, an ``httpx.Timeout``, None (none), or the client's.
T = Timeout | NotGiven


class PageOptions(TypedDict, total=False):
    """The keyword options of a list method: ``limit`` (the page size), ``timeout``."""

    limit: int | None
    timeout: T


@dataclass(frozen=True)
class Listing(Generic[M]):
    """One GET of a paged collection; :meth:`next` is the GET of the page after."""

    path: str
    model: type[M]
    params: Mapping[str, Any]
    timeout: T = NOT_GIVEN
    cursor: str = "cursor"  # the query parameter that asks for the next page

    def next(self, cursor: str) -> Listing[M]:
        return replace(self, params={**self.params, self.cursor: cursor})

    def read(self, client: BaseClient[Any], response: httpx.Response) -> tuple[list[M], str | None]:
        """The page's items and the cursor of the next page (None on the last one)."""
        return client._page_body(response, self.model)


def listing(
    path: str, model: type[M], page: PageOptions, fn: str = "list", spec: Any = PageOptions
) -> Listing[M]:
    """The first page of the list method ``fn``: its options but ``timeout`` are the query, in
    the order of ``spec``, the ``TypedDict`` of those options (:class:`PageOptions`, or one with
    filters besides)."""
    check_options(fn, page, spec)
    params = {key: page.get(key) for key in spec.__annotations__ if key != "timeout"}
    return Listing(path, model, params, page.get("timeout", NOT_GIVEN))


class SyncResource:
    def __init__(self, client: Client) -> None:
        self._client = client

    def _call(self, method: str, path: str, model: type[M], **options: Unpack[RequestOptions]) -> M:
        return self._client._parse(self._client.request(method, path, **options), model)

    def _page(self, listing: Listing[M]) -> SyncPage[M]:
        r = self._client.request(
            "GET", listing.path, params=listing.params, timeout=listing.timeout
        )
        items, cursor = listing.read(self._client, r)
        return SyncPage(items, cursor, lambda c: self._page(listing.next(c)))


class AsyncResource:
    def __init__(self, client: AsyncClient) -> None:
        self._client = client

    async def _call(
        self, method: str, path: str, model: type[M], **options: Unpack[RequestOptions]
    ) -> M:
        return self._client._parse(await self._client.request(method, path, **options), model)

    def _page(self, listing: Listing[M]) -> AsyncPaginator[M]:
        return AsyncPaginator(lambda: self._fetch(listing))

    async def _fetch(self, listing: Listing[M]) -> AsyncPage[M]:
        r = await self._client.request(
            "GET", listing.path, params=listing.params, timeout=listing.timeout
        )
        items, cursor = listing.read(self._client, r)
        return AsyncPage(items, cursor, lambda c: self._fetch(listing.next(c)))
