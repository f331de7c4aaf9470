"""Base classes of the resources: typed GET/POST/... helpers over the client's request loop."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, TypeVar

from pydantic import BaseModel

from skillmatch_client._base import NOT_GIVEN, NotGiven, Timeout
from skillmatch_client._pagination import AsyncPage, AsyncPaginator, SyncPage

if TYPE_CHECKING:
    from skillmatch_client._client import AsyncClient, Client

M = TypeVar("M", bound=BaseModel)


class SyncResource:
    def __init__(self, client: Client) -> None:
        self._client = client

    def _call(
        self,
        method: str,
        path: str,
        model: type[M],
        *,
        params: Mapping[str, Any] | None = None,
        json: Any = None,
        headers: Mapping[str, str] | None = None,
        timeout: Timeout | NotGiven = NOT_GIVEN,
    ) -> M:
        response = self._client.request(
            method, path, params=params, json=json, headers=headers, timeout=timeout
        )
        return self._client._parse(response, model)

    def _page(
        self,
        path: str,
        model: type[M],
        params: Mapping[str, Any],
        timeout: Timeout | NotGiven = NOT_GIVEN,
    ) -> SyncPage[M]:
        response = self._client.request("GET", path, params=params, timeout=timeout)
        items, cursor = self._client._page_body(response, model)

        def fetch(next_cursor: str) -> SyncPage[M]:
            return self._page(path, model, {**params, "cursor": next_cursor}, timeout)

        return SyncPage(items, cursor, fetch)


class AsyncResource:
    def __init__(self, client: AsyncClient) -> None:
        self._client = client

    async def _call(
        self,
        method: str,
        path: str,
        model: type[M],
        *,
        params: Mapping[str, Any] | None = None,
        json: Any = None,
        headers: Mapping[str, str] | None = None,
        timeout: Timeout | NotGiven = NOT_GIVEN,
    ) -> M:
        response = await self._client.request(
            method, path, params=params, json=json, headers=headers, timeout=timeout
        )
        return self._client._parse(response, model)

    async def _fetch_page(
        self,
        path: str,
        model: type[M],
        params: Mapping[str, Any],
        timeout: Timeout | NotGiven = NOT_GIVEN,
    ) -> AsyncPage[M]:
        response = await self._client.request("GET", path, params=params, timeout=timeout)
        items, cursor = self._client._page_body(response, model)

        async def fetch(next_cursor: str) -> AsyncPage[M]:
            return await self._fetch_page(path, model, {**params, "cursor": next_cursor}, timeout)

        return AsyncPage(items, cursor, fetch)

    def _page(
        self,
        path: str,
        model: type[M],
        params: Mapping[str, Any],
        timeout: Timeout | NotGiven = NOT_GIVEN,
    ) -> AsyncPaginator[M]:
        return AsyncPaginator(lambda: self._fetch_page(path, model, params, timeout))
