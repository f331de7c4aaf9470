"""``/libraries``: browse the registry, upload versions, move aliases, edit tags and
descriptions."""

from __future__ import annotations

import builtins
import functools
import json
import os
from collections.abc import Sequence
from typing import IO, Any

from skillmatch_client._base import NOT_GIVEN, path
from skillmatch_client._pagination import AsyncPaginator, SyncPage
from skillmatch_client.resources._resource import AsyncResource, Listing, SyncResource, T
from skillmatch_client.types import Alias, AliasEvent, Library, LibraryVersion, Verification

__all__ = ["Libraries", "AsyncLibraries"]


def _lib(name: str, *rest: str | int) -> str:
    """``/libraries/{name}/...``."""
    return path("libraries", name, *rest)


def _version_update(
    tags: Sequence[str] | None,
    add_tags: Sequence[str] | None,
    remove_tags: Sequence[str] | None,
    description: str | None,
) -> dict[str, Any]:
    """The body of ``PATCH .../versions/{version}``."""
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
    """The body of ``POST .../versions``."""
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


def _upload_params(
    lineage: dict[str, Any] | None,
    tags: Sequence[str] | None,
    description: str | None,
    alias: str | None,
) -> dict[str, Any]:
    """The query of an upload: the version's metadata (the body is the archive)."""
    return {
        "tags": builtins.list(tags) if tags else None,
        "alias": alias,
        "description": description,
        "lineage": json.dumps(lineage) if lineage is not None else None,
    }


def _upload_headers(f: IO[bytes], compress: bool) -> dict[str, str]:
    from skillmatch_client import _archive

    # An explicit length: the body is streamed from the file, not sent chunked.
    media = _archive.GZIP if compress else _archive.TAR
    return {"Content-Type": media, "Content-Length": str(_archive.size_of(f))}


def _alias_history_path(name: str, alias: str | None) -> str:
    return _lib(name, "alias-history") if alias is None else _lib(name, "aliases", alias, "history")


class Libraries(SyncResource):
    def list(self, *, limit: int | None = None, timeout: T = NOT_GIVEN) -> SyncPage[Library]:
        """Libraries by name (``limit``: the page size); iterate the page for all of them."""
        return self._page(Listing("/libraries", Library, {"limit": limit}, timeout))

    def get(self, name: str, *, timeout: T = NOT_GIVEN) -> Library:
        return self._call("GET", _lib(name), Library, timeout=timeout)

    def update(self, name: str, *, description: str, timeout: T = NOT_GIVEN) -> Library:
        body = {"description": description}
        return self._call("PATCH", _lib(name), Library, json=body, timeout=timeout)

    def versions(
        self, name: str, *, limit: int | None = None, timeout: T = NOT_GIVEN
    ) -> SyncPage[LibraryVersion]:
        """Versions of a library, newest first."""
        p = _lib(name, "versions")
        return self._page(Listing(p, LibraryVersion, {"limit": limit}, timeout))

    def get_version(self, name: str, version: int, *, timeout: T = NOT_GIVEN) -> LibraryVersion:
        return self._call("GET", _lib(name, "versions", version), LibraryVersion, timeout=timeout)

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
        """Replace (``tags``) or edit (``add_tags``/``remove_tags``) tags, or the
        ``description``. A version's bytes never change."""
        body = _version_update(tags, add_tags, remove_tags, description)
        p = _lib(name, "versions", version)
        return self._call("PATCH", p, LibraryVersion, json=body, timeout=timeout)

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
        """Register a version from a library directory *on the server* (admin): the server
        reads it only below its SKILLMATCH_IMPORT_ROOT (403 without one). To send a library
        from this machine, :meth:`upload` it. ``.created`` is False when identical content was
        already registered."""
        body = _register_body(artifact_path, lineage, tags, description, alias)
        p = _lib(name, "versions")
        return self._call("POST", p, LibraryVersion, json=body, timeout=timeout)

    def upload(
        self,
        name: str,
        path: str | os.PathLike[str],
        *,
        lineage: dict[str, Any] | None = None,
        tags: Sequence[str] | None = None,
        description: str | None = None,
        alias: str | None = None,
        compress: bool = False,
        timeout: T = NOT_GIVEN,
    ) -> LibraryVersion:
        """Upload the library directory ``path`` (on this machine) as the next version of
        ``name``: packed as a tar archive (gzip with ``compress``) of its manifest and the
        files it lists. The server checks it before storing anything (422 naming the file and
        field); ``.created`` is False when identical content was already registered."""
        from skillmatch_client import _archive

        with _archive.pack_library(path, compress=compress) as f:
            return self._call(
                "POST",
                _lib(name, "versions"),
                LibraryVersion,
                params=_upload_params(lineage, tags, description, alias),
                content=_archive.FileBody(f),
                headers=_upload_headers(f, compress),
                timeout=timeout,
            )

    def verify(self, name: str, version: int, *, timeout: T = NOT_GIVEN) -> Verification:
        """Check every checksum of the stored artifact (409 ``artifact_corrupted`` if not)."""
        p = _lib(name, "versions", version, "verify")
        return self._call("GET", p, Verification, timeout=timeout)

    def aliases(
        self, name: str, *, limit: int | None = None, timeout: T = NOT_GIVEN
    ) -> SyncPage[Alias]:
        return self._page(Listing(_lib(name, "aliases"), Alias, {"limit": limit}, timeout))

    def get_alias(self, name: str, alias: str, *, timeout: T = NOT_GIVEN) -> Alias:
        return self._call("GET", _lib(name, "aliases", alias), Alias, timeout=timeout)

    def set_alias(self, name: str, alias: str, version: int, *, timeout: T = NOT_GIVEN) -> Alias:
        """Point ``name:alias`` at ``version`` (created if new; the move is logged)."""
        body = {"version": int(version)}
        return self._call("PUT", _lib(name, "aliases", alias), Alias, json=body, timeout=timeout)

    def alias_history(
        self,
        name: str,
        alias: str | None = None,
        *,
        limit: int | None = None,
        timeout: T = NOT_GIVEN,
    ) -> SyncPage[AliasEvent]:
        """Alias moves, newest first: of one alias, or of every alias of the library."""
        p = _alias_history_path(name, alias)
        return self._page(Listing(p, AliasEvent, {"limit": limit}, timeout))


class AsyncLibraries(AsyncResource):
    def list(self, *, limit: int | None = None, timeout: T = NOT_GIVEN) -> AsyncPaginator[Library]:
        return self._page(Listing("/libraries", Library, {"limit": limit}, timeout))

    async def get(self, name: str, *, timeout: T = NOT_GIVEN) -> Library:
        return await self._call("GET", _lib(name), Library, timeout=timeout)

    async def update(self, name: str, *, description: str, timeout: T = NOT_GIVEN) -> Library:
        body = {"description": description}
        return await self._call("PATCH", _lib(name), Library, json=body, timeout=timeout)

    def versions(
        self, name: str, *, limit: int | None = None, timeout: T = NOT_GIVEN
    ) -> AsyncPaginator[LibraryVersion]:
        p = _lib(name, "versions")
        return self._page(Listing(p, LibraryVersion, {"limit": limit}, timeout))

    async def get_version(
        self, name: str, version: int, *, timeout: T = NOT_GIVEN
    ) -> LibraryVersion:
        p = _lib(name, "versions", version)
        return await self._call("GET", p, LibraryVersion, timeout=timeout)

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
        body = _version_update(tags, add_tags, remove_tags, description)
        p = _lib(name, "versions", version)
        return await self._call("PATCH", p, LibraryVersion, json=body, timeout=timeout)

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
        body = _register_body(artifact_path, lineage, tags, description, alias)
        p = _lib(name, "versions")
        return await self._call("POST", p, LibraryVersion, json=body, timeout=timeout)

    async def upload(
        self,
        name: str,
        path: str | os.PathLike[str],
        *,
        lineage: dict[str, Any] | None = None,
        tags: Sequence[str] | None = None,
        description: str | None = None,
        alias: str | None = None,
        compress: bool = False,
        timeout: T = NOT_GIVEN,
    ) -> LibraryVersion:
        """:meth:`Libraries.upload`, awaitable (the archive is packed in a worker thread)."""
        import anyio

        from skillmatch_client import _archive

        f = await anyio.to_thread.run_sync(
            functools.partial(_archive.pack_library, path, compress=compress)
        )
        with f:
            return await self._call(
                "POST",
                _lib(name, "versions"),
                LibraryVersion,
                params=_upload_params(lineage, tags, description, alias),
                content=_archive.AsyncFileBody(f),
                headers=_upload_headers(f, compress),
                timeout=timeout,
            )

    async def verify(self, name: str, version: int, *, timeout: T = NOT_GIVEN) -> Verification:
        p = _lib(name, "versions", version, "verify")
        return await self._call("GET", p, Verification, timeout=timeout)

    def aliases(
        self, name: str, *, limit: int | None = None, timeout: T = NOT_GIVEN
    ) -> AsyncPaginator[Alias]:
        return self._page(Listing(_lib(name, "aliases"), Alias, {"limit": limit}, timeout))

    async def get_alias(self, name: str, alias: str, *, timeout: T = NOT_GIVEN) -> Alias:
        return await self._call("GET", _lib(name, "aliases", alias), Alias, timeout=timeout)

    async def set_alias(
        self, name: str, alias: str, version: int, *, timeout: T = NOT_GIVEN
    ) -> Alias:
        body = {"version": int(version)}
        p = _lib(name, "aliases", alias)
        return await self._call("PUT", p, Alias, json=body, timeout=timeout)

    def alias_history(
        self,
        name: str,
        alias: str | None = None,
        *,
        limit: int | None = None,
        timeout: T = NOT_GIVEN,
    ) -> AsyncPaginator[AliasEvent]:
        p = _alias_history_path(name, alias)
        return self._page(Listing(p, AliasEvent, {"limit": limit}, timeout))
