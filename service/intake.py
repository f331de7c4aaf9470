"""Library versions arriving over HTTP (``POST /libraries/{name}/versions``).

An **upload** is a tar archive, plain or gzip, as the request body. It is streamed into a
locked staging directory of the artifact store (``ArtifactStore.staging``) under
``max_upload_bytes``, extracted there by ``service.archive`` (regular files only, capped),
checked (``trainer.library.check``: the schema, every tensor, one load), and only then
renamed into place and recorded. Any refusal leaves nothing: the staging directory is removed,
and a sweep (``ArtifactStore.cleanup``) removes what killed writers left behind.

A **path on the server** (JSON ``{"artifact_path"}``) is the operator's route: refused (403)
unless ``import_root`` is set, and then read only below it, walking each directory with
``O_NOFOLLOW`` (a symlink anywhere is refused, a hard-linked file too) and copying the
manifest and the files it lists into a staging directory, which goes through the same checks.
Errors about that path say one thing whatever the cause (missing, outside, a symlink, not a
directory), so they reveal nothing about the server's files; no response names a server path.
"""

from __future__ import annotations

import logging
import os
import stat
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import anyio

from service import archive, registration, registry
from service.artifacts import Staging, check_stored_library
from service.config import Settings
from service.errors import Invalid, ServiceError
from service.schemas import VersionCreate, VersionCreated
from service.state import ServiceState
from trainer.library.files import MAX_MANIFEST_BYTES, parse_json
from trainer.library.format import MANIFEST, LibraryError

log = logging.getLogger(__name__)

UPLOAD = ".upload"  # the archive as received, inside the staging dir (no library file is hidden)
ARCHIVE_TYPES = (
    "application/x-tar",
    "application/tar",
    "application/gzip",
    "application/x-gzip",
    "application/x-gtar",
    "application/octet-stream",
)
WRITE_CHUNK = 1 << 20
_NOFOLLOW = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK  # NONBLOCK: a fifo must not hang us


@dataclass(frozen=True)
class Limits:
    upload_bytes: int
    artifact_bytes: int
    files: int

    @classmethod
    def of(cls, settings: Settings) -> Limits:
        return cls(
            settings.max_upload_bytes, settings.max_artifact_bytes, settings.max_artifact_files
        )


@dataclass(frozen=True)
class VersionMeta:
    """What a registration records beside the bytes (query parameters of an upload, fields of
    a JSON registration)."""

    lineage: dict[str, Any] | None = None
    tags: tuple[str, ...] = ()
    description: str = ""
    alias: str | None = None


def parse_lineage(text: str | None) -> dict[str, Any] | None:
    """The ``lineage`` query parameter of an upload: a JSON object (or absent)."""
    if text is None:
        return None
    try:
        value = parse_json(text.encode(), "lineage")
    except LibraryError:
        value = None
    if not isinstance(value, dict):
        raise Invalid('lineage must be a JSON object, e.g. {"run": 7}', code="invalid_lineage")
    return value


def _check_meta(name: str, meta: VersionMeta) -> None:
    """Refuse a bad name or alias before a byte of the body is read."""
    registry.check_name(name)
    if meta.alias is not None:
        registry.check_alias(meta.alias)


# --- uploads ---------------------------------------------------------------------------------


async def upload_version(
    state: ServiceState,
    name: str,
    meta: VersionMeta,
    body: AsyncIterator[bytes],
    declared_length: int | None,
) -> VersionCreated:
    """Register the tar (or tar.gz) archive streamed as ``body`` as the next version of
    ``name``: 201/200 as ``registration.register_version``, 413 past a cap, 422 for anything wrong."""
    _check_meta(name, meta)
    limits = Limits.of(state.settings)
    if declared_length is not None and declared_length > limits.upload_bytes:
        raise archive.too_large("the upload", limits.upload_bytes)
    st = state.store.open_staging()
    try:
        await _receive(body, st.path / UPLOAD, limits.upload_bytes)
        return await anyio.to_thread.run_sync(_register_archive, state, name, meta, st, limits)
    finally:
        await anyio.to_thread.run_sync(_finish, state, st)


async def _receive(body: AsyncIterator[bytes], path: Path, limit: int) -> None:
    """Stream the body into ``path``; 413 as soon as it passes ``limit`` bytes."""
    total = 0
    buf = bytearray()
    with path.open("xb") as f:
        async for chunk in body:
            total += len(chunk)
            if total > limit:
                raise archive.too_large("the upload", limit)
            buf += chunk
            if len(buf) >= WRITE_CHUNK:
                await anyio.to_thread.run_sync(f.write, bytes(buf))
                buf.clear()
        if buf:
            await anyio.to_thread.run_sync(f.write, bytes(buf))
    if total == 0:
        raise Invalid(
            "the body is empty: send the library directory as a tar archive (plain or gzip)",
            code="invalid_archive",
        )


def _register_archive(
    state: ServiceState, name: str, meta: VersionMeta, st: Staging, limits: Limits
) -> VersionCreated:
    names = archive.extract(
        st.path / UPLOAD, st.path, max_files=limits.files, max_bytes=limits.artifact_bytes
    )
    (st.path / UPLOAD).unlink()
    return _register_staged(state, name, meta, st, names)


def _finish(state: ServiceState, st: Staging) -> None:
    failed = not st.committed
    st.close()
    if failed:  # also sweep what writers killed earlier left behind
        state.store.cleanup()


# --- the shared end: check, store, record ----------------------------------------------------


def _register_staged(
    state: ServiceState, name: str, meta: VersionMeta, st: Staging, names: list[str]
) -> VersionCreated:
    manifest, digest = check_stored_library(st.path)
    extra = sorted(set(names) - {MANIFEST, *manifest["files"]})
    if extra:
        raise Invalid(
            f"{extra[0]} is not listed in manifest.json: a library holds the manifest and the "
            "files it lists, nothing else",
            code="invalid_artifact",
            detail={"file": extra[0], "field": "files"},
        )
    stored = state.store.commit(st, manifest, digest)
    with state.sessions() as session:
        reg = registration.record_version(
            session,
            name,
            stored,
            meta.lineage,
            tags=list(meta.tags),
            description=meta.description,
            alias=meta.alias,
        )
        read = registry.read_version(session, name, reg.version)
    return VersionCreated(**read.model_dump(), created=reg.created)


# --- a directory below the import root (admin) -----------------------------------------------


def import_version(state: ServiceState, name: str, body: VersionCreate) -> VersionCreated:
    """Register the library directory ``body.artifact_path`` (below ``import_root``)."""
    meta = VersionMeta(body.lineage, tuple(body.tags), body.description, body.alias)
    _check_meta(name, meta)
    root = state.settings.import_root
    if root is None:
        raise ServiceError(
            "registration from a path on the server is disabled: upload the library as a tar "
            "archive (Content-Type: application/x-tar); an operator can allow paths below "
            "SKILLMATCH_IMPORT_ROOT",
            code="path_import_disabled",
            status_code=403,
        )
    limits = Limits.of(state.settings)
    st = state.store.open_staging()
    try:
        names = copy_below(root, body.artifact_path, st.path, limits)
        return _register_staged(state, name, meta, st, names)
    finally:
        _finish(state, st)


def _outside() -> Invalid:
    return Invalid(
        "artifact_path must name a library directory below the import root, reached without "
        "symlinks",
        code="invalid_artifact_path",
    )


def _relative_parts(root: Path, requested: str) -> list[str]:
    p = Path(requested)
    rel = p
    if p.is_absolute():
        for base in (Path(os.path.abspath(root)), Path(os.path.realpath(root))):
            if p.is_relative_to(base):
                rel = p.relative_to(base)
                break
        else:
            raise _outside()
    parts = [x for x in rel.parts if x != "."]
    if ".." in parts or "\x00" in requested:
        raise _outside()
    return parts


def _open_below(root: Path, parts: list[str]) -> int:
    """A directory fd of ``root/parts...``, each step taken without following a symlink."""
    try:
        fd = os.open(os.path.realpath(root), os.O_RDONLY | os.O_DIRECTORY)
    except OSError as e:
        log.warning("the import root cannot be opened: %s", e)
        raise _outside() from None
    for part in parts:
        try:
            nxt = os.open(part, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW, dir_fd=fd)
        except OSError:
            os.close(fd)
            raise _outside() from None
        os.close(fd)
        fd = nxt
    return fd


def _open_file(dir_fd: int, name: str) -> tuple[int, os.stat_result]:
    """An fd of the regular file ``name`` in ``dir_fd``: not a symlink, not hard-linked."""
    try:
        before = os.stat(name, dir_fd=dir_fd, follow_symlinks=False)
    except FileNotFoundError:
        raise Invalid(
            f"{name} is missing", code="invalid_artifact", detail={"file": name}
        ) from None
    if stat.S_ISLNK(before.st_mode):
        raise Invalid(
            f"{name} is a symlink: symlinks are refused",
            code="invalid_artifact",
            detail={"file": name},
        )
    if not stat.S_ISREG(before.st_mode):
        raise Invalid(
            f"{name} is not a regular file", code="invalid_artifact", detail={"file": name}
        )
    if before.st_nlink != 1:
        raise Invalid(
            f"{name} has other hard links: copy the library without them",
            code="invalid_artifact",
            detail={"file": name},
        )
    fd = os.open(name, _NOFOLLOW, dir_fd=dir_fd)
    st = os.fstat(fd)
    if (st.st_ino, st.st_dev) != (before.st_ino, before.st_dev) or not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise Invalid(f"{name} changed while it was read", code="invalid_artifact")
    return fd, st


def copy_below(root: Path, requested: str, dest: Path, limits: Limits) -> list[str]:
    """Copy the library directory ``requested`` (below ``root``) into ``dest``: its manifest
    and the files the manifest lists. The names copied."""
    dir_fd = _open_below(root, _relative_parts(root, requested))
    try:
        raw = _copy(dir_fd, MANIFEST, dest, MAX_MANIFEST_BYTES, keep=True)[0]
        try:
            manifest = parse_json(raw, MANIFEST)
        except LibraryError as e:
            raise Invalid(e.reason, code="invalid_artifact", detail={"file": MANIFEST}) from None
        files = manifest.get("files") if isinstance(manifest, dict) else None
        names = [n for n in files if isinstance(n, str)] if isinstance(files, dict) else []
        if len(names) + 1 > limits.files:
            raise Invalid(
                f"the library has more than {limits.files} files", code="invalid_artifact"
            )
        left = limits.artifact_bytes - len(raw)
        for n in names:
            if not archive.FILE_NAME.match(n):
                raise Invalid(
                    f"manifest.json lists an invalid file name {n!r}",
                    code="invalid_artifact",
                    detail={"file": MANIFEST, "field": "files"},
                )
            left -= _copy(dir_fd, n, dest, left)[1]
    finally:
        os.close(dir_fd)
    return [MANIFEST, *names]


def _copy(
    dir_fd: int, name: str, dest: Path, limit: int, *, keep: bool = False
) -> tuple[bytes, int]:
    """Copy one file into ``dest`` (413 past ``limit`` bytes): its bytes when ``keep``, and
    its size."""
    fd, st = _open_file(dir_fd, name)
    if st.st_size > limit:
        os.close(fd)
        raise archive.too_large("the library's files", limit)
    kept = bytearray()
    size = 0
    with os.fdopen(fd, "rb") as src, (dest / name).open("xb") as out:
        while chunk := src.read(archive.CHUNK):
            size += len(chunk)
            if size > limit:
                raise archive.too_large("the library's files", limit)
            out.write(chunk)
            if keep:
                kept += chunk
        out.flush()
        os.fsync(out.fileno())
    return bytes(kept), size
