"""``/libraries``: browse the registry, move aliases, edit tags and descriptions."""

from __future__ import annotations

import builtins
from collections.abc import Sequence
from typing import Any

from skillmatch_client._base import NOT_GIVEN, NotGiven, Timeout, path
from skillmatch_client._pagination import AsyncPaginator, SyncPage
from skillmatch_client.resources._resource import AsyncResource, SyncResource
from skillmatch_client.types import Alias, AliasEvent, Library, LibraryVersion, Verification

__all__ = ["Libraries", "AsyncLibraries"]

T = Timeout | NotGiven


def _version_update(
    tags: Sequence[str] | None,
    add_tags: Sequence[str] | None,
    remove_tags: Sequence[str] | None,
    description: str | None,
) -> dict[str, Any]:
    body: dict[str, Any] = {}
    if tags is not None:
        body["tags"] = builtins.list(tags)
    if add_tags:
        body["add_tags"] = builtins.list(add_tags)
    if remove_tags:
        body["remove_tags"] = builtins.list(remove_tags)
    if description is not None:
        body["description"] = description
    return body


def _register_body(
    artifact_path: str,
    lineage: dict[str, Any] | None,
    tags: Sequence[str] | None,
    description: str | None,
    alias: str | None,
) -> dict[str, Any]:
    body: dict[str, Any] = {"artifact_path": str(artifact_path)}
    if lineage is not None:
        body["lineage"] = lineage
    if tags:
        body["tags"] = builtins.list(tags)
    if description is not None:
        body["description"] = description
    if alias is not None:
        body["alias"] = alias
    return body


def _alias_history_path(name: str, alias: str | None) -> str:
    if alias is None:
        return path("libraries", name, "alias-history")
    return path("libraries", name, "aliases", alias, "history")


class Libraries(SyncResource):
    def list(self, *, limit: int | None = None, timeout: T = NOT_GIVEN) -> SyncPage[Library]:
        """Libraries by name; iterate the page for all of them."""
        return self._page("/libraries", Library, {"limit": limit}, timeout)

    def get(self, name: str, *, timeout: T = NOT_GIVEN) -> Library:
        return self._call("GET", path("libraries", name), Library, timeout=timeout)

    def update(self, name: str, *, description: str, timeout: T = NOT_GIVEN) -> Library:
        return self._call(
            "PATCH",
            path("libraries", name),
            Library,
            json={"description": description},
            timeout=timeout,
        )

    def versions(
        self, name: str, *, limit: int | None = None, timeout: T = NOT_GIVEN
    ) -> SyncPage[LibraryVersion]:
        """Versions of a library, newest first."""
        return self._page(
            path("libraries", name, "versions"), LibraryVersion, {"limit": limit}, timeout
        )

    def get_version(self, name: str, version: int, *, timeout: T = NOT_GIVEN) -> LibraryVersion:
        return self._call(
            "GET", path("libraries", name, "versions", version), LibraryVersion, timeout=timeout
        )

    def update_version(
        self,
        name: str,
        version: int,
        *,
        tags: Sequence[str] | None = None,
        add_tags: Sequence[str] | None = None,
        remove_tags: Sequence[str] | None = None,
        description: str | None = None,
        timeout: T = NOT_GIVEN,
    ) -> LibraryVersion:
        """Replace (``tags``) or edit (``add_tags``/``remove_tags``) tags, or the description.
        A version's bytes never change."""
        return self._call(
            "PATCH",
            path("libraries", name, "versions", version),
            LibraryVersion,
            json=_version_update(tags, add_tags, remove_tags, description),
            timeout=timeout,
        )

    def register(
        self,
        name: str,
        artifact_path: str,
        *,
        lineage: dict[str, Any] | None = None,
        tags: Sequence[str] | None = None,
        description: str | None = None,
        alias: str | None = None,
        timeout: T = NOT_GIVEN,
    ) -> LibraryVersion:
        """Register a version from a library directory *on the server* (admin).
        ``.created`` is False when identical content was already registered."""
        return self._call(
            "POST",
            path("libraries", name, "versions"),
            LibraryVersion,
            json=_register_body(artifact_path, lineage, tags, description, alias),
            timeout=timeout,
        )

    def verify(self, name: str, version: int, *, timeout: T = NOT_GIVEN) -> Verification:
        """Check every checksum of the stored artifact (409 ``artifact_corrupted`` if not)."""
        return self._call(
            "GET",
            path("libraries", name, "versions", version, "verify"),
            Verification,
            timeout=timeout,
        )

    def aliases(
        self, name: str, *, limit: int | None = None, timeout: T = NOT_GIVEN
    ) -> SyncPage[Alias]:
        return self._page(path("libraries", name, "aliases"), Alias, {"limit": limit}, timeout)

    def get_alias(self, name: str, alias: str, *, timeout: T = NOT_GIVEN) -> Alias:
        return self._call("GET", path("libraries", name, "aliases", alias), Alias, timeout=timeout)

    def set_alias(self, name: str, alias: str, version: int, *, timeout: T = NOT_GIVEN) -> Alias:
        """Point ``name:alias`` at ``version`` (created if new; the move is logged)."""
        return self._call(
            "PUT",
            path("libraries", name, "aliases", alias),
            Alias,
            json={"version": int(version)},
            timeout=timeout,
        )

    def alias_history(
        self,
        name: str,
        alias: str | None = None,
        *,
        limit: int | None = None,
        timeout: T = NOT_GIVEN,
    ) -> SyncPage[AliasEvent]:
        """Alias moves, newest first: of one alias, or of every alias of the library."""
        return self._page(_alias_history_path(name, alias), AliasEvent, {"limit": limit}, timeout)


class AsyncLibraries(AsyncResource):
    def list(self, *, limit: int | None = None, timeout: T = NOT_GIVEN) -> AsyncPaginator[Library]:
        return self._page("/libraries", Library, {"limit": limit}, timeout)

    async def get(self, name: str, *, timeout: T = NOT_GIVEN) -> Library:
        return await self._call("GET", path("libraries", name), Library, timeout=timeout)

    async def update(self, name: str, *, description: str, timeout: T = NOT_GIVEN) -> Library:
        return await self._call(
            "PATCH",
            path("libraries", name),
            Library,
            json={"description": description},
            timeout=timeout,
        )

    def versions(
        self, name: str, *, limit: int | None = None, timeout: T = NOT_GIVEN
    ) -> AsyncPaginator[LibraryVersion]:
        return self._page(
            path("libraries", name, "versions"), LibraryVersion, {"limit": limit}, timeout
        )

    async def get_version(
        self, name: str, version: int, *, timeout: T = NOT_GIVEN
    ) -> LibraryVersion:
        return await self._call(
            "GET", path("libraries", name, "versions", version), LibraryVersion, timeout=timeout
        )

    async def update_version(
        self,
        name: str,
        version: int,
        *,
        tags: Sequence[str] | None = None,
        add_tags: Sequence[str] | None = None,
        remove_tags: Sequence[str] | None = None,
        description: str | None = None,
        timeout: T = NOT_GIVEN,
    ) -> LibraryVersion:
        return await self._call(
            "PATCH",
            path("libraries", name, "versions", version),
            LibraryVersion,
            json=_version_update(tags, add_tags, remove_tags, description),
            timeout=timeout,
        )

    async def register(
        self,
        name: str,
        artifact_path: str,
        *,
        lineage: dict[str, Any] | None = None,
        tags: Sequence[str] | None = None,
        description: str | None = None,
        alias: str | None = None,
        timeout: T = NOT_GIVEN,
    ) -> LibraryVersion:
        return await self._call(
            "POST",
            path("libraries", name, "versions"),
            LibraryVersion,
            json=_register_body(artifact_path, lineage, tags, description, alias),
            timeout=timeout,
        )

    async def verify(self, name: str, version: int, *, timeout: T = NOT_GIVEN) -> Verification:
        return await self._call(
            "GET",
            path("libraries", name, "versions", version, "verify"),
            Verification,
            timeout=timeout,
        )

    def aliases(
        self, name: str, *, limit: int | None = None, timeout: T = NOT_GIVEN
    ) -> AsyncPaginator[Alias]:
        return self._page(path("libraries", name, "aliases"), Alias, {"limit": limit}, timeout)

    async def get_alias(self, name: str, alias: str, *, timeout: T = NOT_GIVEN) -> Alias:
        return await self._call(
            "GET", path("libraries", name, "aliases", alias), Alias, timeout=timeout
        )

    async def set_alias(
        self, name: str, alias: str, version: int, *, timeout: T = NOT_GIVEN
    ) -> Alias:
        return await self._call(
            "PUT",
            path("libraries", name, "aliases", alias),
            Alias,
            json={"version": int(version)},
            timeout=timeout,
        )

    def alias_history(
        self,
        name: str,
        alias: str | None = None,
        *,
        limit: int | None = None,
        timeout: T = NOT_GIVEN,
    ) -> AsyncPaginator[AliasEvent]:
        return self._page(_alias_history_path(name, alias), AliasEvent, {"limit": limit}, timeout)
