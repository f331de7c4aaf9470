"""``POST /select`` and ``/selections``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from skillmatch_client._base import NOT_GIVEN, path
from skillmatch_client._pagination import AsyncPaginator, SyncPage
from skillmatch_client.resources._resource import AsyncResource, Listing, SyncResource, T
from skillmatch_client.tasks import TaskLike, task_to_dict
from skillmatch_client.types import Selection

__all__ = ["Selections", "AsyncSelections", "select_body"]

PNG = {"Accept": "image/png"}


def select_body(
    library: str,
    task: TaskLike,
    method: str,
    metric: str | None,
    variant: str | None,
    seed: int | None,
    sampling: Mapping[str, Any] | None,
    budget: Mapping[str, Any] | None,
    scene: str | None = None,
) -> dict[str, Any]:
    body: dict[str, Any] = {"library": library, "task": task_to_dict(task), "method": method}
    for key, value in (("metric", metric), ("variant", variant), ("seed", seed), ("scene", scene)):
        if value is not None:
            body[key] = value
    if sampling is not None:
        body["sampling"] = dict(sampling)
    if budget is not None:
        body["budget"] = dict(budget)
    return body


class Selections(SyncResource):
    def create(
        self,
        *,
        library: str,
        task: TaskLike,
        method: str = "cem",
        metric: str | None = None,
        variant: str | None = None,
        seed: int | None = None,
        sampling: Mapping[str, Any] | None = None,
        budget: Mapping[str, Any] | None = None,
        scene: str | None = None,
        timeout: T = NOT_GIVEN,
    ) -> Selection:
        """``POST /select`` (also ``client.select(...)``); ``scene``: an obstacle layout of the
        library's env the task runs in."""
        body = select_body(library, task, method, metric, variant, seed, sampling, budget, scene)
        return self._call("POST", "/select", Selection, json=body, timeout=timeout)

    def get(self, selection_id: str, *, timeout: T = NOT_GIVEN) -> Selection:
        return self._call("GET", path("selections", selection_id), Selection, timeout=timeout)

    def list(self, *, limit: int | None = None, timeout: T = NOT_GIVEN) -> SyncPage[Selection]:
        """Stored selections, newest first (``limit``: the page size; iterate for all)."""
        return self._page(Listing("/selections", Selection, {"limit": limit}, timeout))

    def landscape(
        self, selection_id: str, *, segment: int = 0, resolution: int = 41, timeout: T = NOT_GIVEN
    ) -> bytes:
        """PNG of the EPIC loss over a 2-D slice of skill space through z*."""
        p = path("selections", selection_id, "landscape.png")
        q = {"segment": segment, "resolution": resolution}
        return self._client.request("GET", p, params=q, headers=PNG, timeout=timeout).content


class AsyncSelections(AsyncResource):
    async def create(
        self,
        *,
        library: str,
        task: TaskLike,
        method: str = "cem",
        metric: str | None = None,
        variant: str | None = None,
        seed: int | None = None,
        sampling: Mapping[str, Any] | None = None,
        budget: Mapping[str, Any] | None = None,
        scene: str | None = None,
        timeout: T = NOT_GIVEN,
    ) -> Selection:
        body = select_body(library, task, method, metric, variant, seed, sampling, budget, scene)
        return await self._call("POST", "/select", Selection, json=body, timeout=timeout)

    async def get(self, selection_id: str, *, timeout: T = NOT_GIVEN) -> Selection:
        return await self._call("GET", path("selections", selection_id), Selection, timeout=timeout)

    def list(
        self, *, limit: int | None = None, timeout: T = NOT_GIVEN
    ) -> AsyncPaginator[Selection]:
        return self._page(Listing("/selections", Selection, {"limit": limit}, timeout))

    async def landscape(
        self, selection_id: str, *, segment: int = 0, resolution: int = 41, timeout: T = NOT_GIVEN
    ) -> bytes:
        p = path("selections", selection_id, "landscape.png")
        q = {"segment": segment, "resolution": resolution}
        r = await self._client.request("GET", p, params=q, headers=PNG, timeout=timeout)
        return r.content
