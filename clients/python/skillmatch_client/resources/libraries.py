"""``/libraries``: browse the registry, move aliases, edit tags and descriptions."""

from __future__ import annotations

import builtins
from collections.abc import Sequence
from typing import Any, TypedDict, Unpack

from skillmatch_client._base import NOT_GIVEN, RequestOptions, check_options, path
from skillmatch_client._pagination import AsyncPaginator, SyncPage
from skillmatch_client.resources._resource import (
    AsyncResource,
    PageOptions,
    SyncResource,
    T,
    listing,
)
from skillmatch_client.types import Alias, AliasEvent, Library, LibraryVersion, Verification

__all__ = ["Libraries", "AsyncLibraries", "VersionUpdate", "RegisterOptions"]


class VersionUpdate(TypedDict, total=False):
    """The keyword options of ``libraries.update_version`` (each optional)."""

    tags: Sequence[str] | None
    add_tags: Sequence[str] | None
    remove_tags: Sequence[str] | None
    description: str | None
    timeout: T


class RegisterOptions(TypedDict, total=False):
    """The keyword options of ``libraries.register`` (each optional)."""

    lineage: dict[str, Any] | None
    tags: Sequence[str] | None
    description: str | None
    alias: str | None
    timeout: T


def _lib(name: str, *rest: str | int) -> str:
    """``/libraries/{name}/...``."""
    return path("libraries", name, *rest)


def _version_update(update: VersionUpdate) -> RequestOptions:
    check_options("update_version", update, VersionUpdate)
    body: dict[str, Any] = {}
    if (tags := update.get("tags")) is not None:
        body["tags"] = builtins.list(tags)
    if add_tags := update.get("add_tags"):
        body["add_tags"] = builtins.list(add_tags)
    if remove_tags := update.get("remove_tags"):
        body["remove_tags"] = builtins.list(remove_tags)
    if (description := update.get("description")) is not None:
        body["description"] = description
    return {"json": body, "timeout": update.get("timeout", NOT_GIVEN)}


def _register(artifact_path: str, options: RegisterOptions) -> RequestOptions:
    check_options("register", options, RegisterOptions)
    body: dict[str, Any] = {"artifact_path": str(artifact_path)}
    if (lineage := options.get("lineage")) is not None:
        body["lineage"] = lineage
    if tags := options.get("tags"):
        body["tags"] = builtins.list(tags)
    if (description := options.get("description")) is not None:
        body["description"] = description
    if (alias := options.get("alias")) is not None:
        body["alias"] = alias
    return {"json": body, "timeout": options.get("timeout", NOT_GIVEN)}


def _alias_history_path(name: str, alias: str | None) -> str:
    return _lib(name, "alias-history") if alias is None else _lib(name, "aliases", alias, "history")


class Libraries(SyncResource):
    def list(self, **page: Unpack[PageOptions]) -> SyncPage[Library]:
        """Libraries by name (``limit``: the page size); iterate the page for all of them."""
        return self._page(listing("/libraries", Library, page))

    def get(self, name: str, *, timeout: T = NOT_GIVEN) -> Library:
        return self._call("GET", _lib(name), Library, timeout=timeout)

    def update(self, name: str, *, description: str, timeout: T = NOT_GIVEN) -> Library:
        body = {"description": description}
        return self._call("PATCH", _lib(name), Library, json=body, timeout=timeout)

    def versions(self, name: str, **page: Unpack[PageOptions]) -> SyncPage[LibraryVersion]:
        """Versions of a library, newest first."""
        return self._page(listing(_lib(name, "versions"), LibraryVersion, page, "versions"))

    def get_version(self, name: str, version: int, *, timeout: T = NOT_GIVEN) -> LibraryVersion:
        return self._call("GET", _lib(name, "versions", version), LibraryVersion, timeout=timeout)

    def update_version(
        self, name: str, version: int, **update: Unpack[VersionUpdate]
    ) -> LibraryVersion:
        """Replace (``tags``) or edit (``add_tags``/``remove_tags``) tags, or the
        ``description``. A version's bytes never change."""
        p = _lib(name, "versions", version)
        return self._call("PATCH", p, LibraryVersion, **_version_update(update))

    def register(
        self, name: str, artifact_path: str, **options: Unpack[RegisterOptions]
    ) -> LibraryVersion:
        """Register a version from a library directory *on the server* (admin), with
        ``lineage``, ``tags``, ``description``, ``alias``. ``.created`` is False when identical
        content was already registered."""
        p = _lib(name, "versions")
        return self._call("POST", p, LibraryVersion, **_register(artifact_path, options))

    def verify(self, name: str, version: int, *, timeout: T = NOT_GIVEN) -> Verification:
        """Check every checksum of the stored artifact (409 ``artifact_corrupted`` if not)."""
        p = _lib(name, "versions", version, "verify")
        return self._call("GET", p, Verification, timeout=timeout)

    def aliases(self, name: str, **page: Unpack[PageOptions]) -> SyncPage[Alias]:
        return self._page(listing(_lib(name, "aliases"), Alias, page, "aliases"))

    def get_alias(self, name: str, alias: str, *, timeout: T = NOT_GIVEN) -> Alias:
        return self._call("GET", _lib(name, "aliases", alias), Alias, timeout=timeout)

    def set_alias(self, name: str, alias: str, version: int, *, timeout: T = NOT_GIVEN) -> Alias:
        """Point ``name:alias`` at ``version`` (created if new; the move is logged)."""
        body = {"version": int(version)}
        return self._call("PUT", _lib(name, "aliases", alias), Alias, json=body, timeout=timeout)

    def alias_history(
        self, name: str, alias: str | None = None, **page: Unpack[PageOptions]
    ) -> SyncPage[AliasEvent]:
        """Alias moves, newest first: of one alias, or of every alias of the library
        (``limit``: the page size; ``timeout``)."""
        p = _alias_history_path(name, alias)
        return self._page(listing(p, AliasEvent, page, "alias_history"))


class AsyncLibraries(AsyncResource):
    def list(self, **page: Unpack[PageOptions]) -> AsyncPaginator[Library]:
        return self._page(listing("/libraries", Library, page))

    async def get(self, name: str, *, timeout: T = NOT_GIVEN) -> Library:
        return await self._call("GET", _lib(name), Library, timeout=timeout)

    async def update(self, name: str, *, description: str, timeout: T = NOT_GIVEN) -> Library:
        body = {"description": description}
        return await self._call("PATCH", _lib(name), Library, json=body, timeout=timeout)

    def versions(self, name: str, **page: Unpack[PageOptions]) -> AsyncPaginator[LibraryVersion]:
        return self._page(listing(_lib(name, "versions"), LibraryVersion, page, "versions"))

    async def get_version(
        self, name: str, version: int, *, timeout: T = NOT_GIVEN
    ) -> LibraryVersion:
        p = _lib(name, "versions", version)
        return await self._call("GET", p, LibraryVersion, timeout=timeout)

    async def update_version(
        self, name: str, version: int, **update: Unpack[VersionUpdate]
    ) -> LibraryVersion:
        p = _lib(name, "versions", version)
        return await self._call("PATCH", p, LibraryVersion, **_version_update(update))

    async def register(
        self, name: str, artifact_path: str, **options: Unpack[RegisterOptions]
    ) -> LibraryVersion:
        p = _lib(name, "versions")
        return await self._call("POST", p, LibraryVersion, **_register(artifact_path, options))

    async def verify(self, name: str, version: int, *, timeout: T = NOT_GIVEN) -> Verification:
        p = _lib(name, "versions", version, "verify")
        return await self._call("GET", p, Verification, timeout=timeout)

    def aliases(self, name: str, **page: Unpack[PageOptions]) -> AsyncPaginator[Alias]:
        return self._page(listing(_lib(name, "aliases"), Alias, page, "aliases"))

    async def get_alias(self, name: str, alias: str, *, timeout: T = NOT_GIVEN) -> Alias:
        return await self._call("GET", _lib(name, "aliases", alias), Alias, timeout=timeout)

    async def set_alias(
        self, name: str, alias: str, version: int, *, timeout: T = NOT_GIVEN
    ) -> Alias:
        body = {"version": int(version)}
        p = _lib(name, "aliases", alias)
        return await self._call("PUT", p, Alias, json=body, timeout=timeout)

    def alias_history(
        self, name: str, alias: str | None = None, **page: Unpack[PageOptions]
    ) -> AsyncPaginator[AliasEvent]:
        p = _alias_history_path(name, alias)
        return self._page(listing(p, AliasEvent, page, "alias_history"))
