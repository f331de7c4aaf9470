"""Content-addressed artifact store: ``<artifact_dir>/<digest>/`` holds one library version.

``digest`` is the sha256 of the version's manifest.json. A version is written into a staging
directory inside the store (copied, or extracted from an upload), fsynced, verified, then
renamed into place (atomic on POSIX), so a crash mid-write leaves only a ``.tmp-*`` directory
that is never visible as a version.

Staging directories, their locks and their clean-up: ``service.staging``.

``verify`` caches its result by the files' identity (size, mtime, ctime, inode) and checks
them again when it changed, so an artifact corrupted while the server runs is reported for that
version only; the loaded libraries are cached likewise (``service.library_loader``).

With a remote (``service.object_store.ObjectStore``, ``SKILLMATCH_ARTIFACT_URL``) the directory
is this process's read-through cache of the object storage, which is the source of truth:
``put`` and ``commit`` store locally as above, then publish before they return (so a version row,
written after them, never names an unpublished version; a retry publishes what a killed writer
did not). ``path``, ``verify`` and ``LibraryLoader.get`` fetch a version missing from the cache
into a staging directory, verify it (every sha256, and the manifest's against the digest) and
only then rename it into the cache: a bad download is a 409 for that version, remembered for
``FETCH_RETRY_S``, and reported to the bucket so that the next publish replaces it.
"""

from __future__ import annotations

import logging
import os
import re
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from service.cache import LRUCache
from service.errors import ArtifactCorrupted, Invalid, ServiceError
from service.object_store import ObjectStore
from service.staging import (
    STALE_TMP_S,
    Staging,
    copy_file,
    fsync_dir,
    open_staging,
    remove_abandoned,
)
from trainer.library.format import MANIFEST, LibraryError, verify_library
from trainer.selection.servable import check_servable

log = logging.getLogger(__name__)

DIGEST_RE = re.compile(r"^[0-9a-f]{64}$")
VERIFY_CACHE_SIZE = 256
FETCH_RETRY_S = 30.0  # a version that could not be fetched is not asked for again before this

# What identifies the bytes of an artifact directory without reading them: its inode and, per
# entry, (name, size, mtime_ns, ctime_ns, inode). None: the directory is gone.
Identity = tuple[int, tuple[tuple[str, int, int, int, int], ...]] | None
Check = Callable[[Path], tuple[dict[str, Any], str]]


def identity(path: Path) -> Identity:
    try:
        st = os.stat(path)
        entries = []
        with os.scandir(path) as it:
            for e in it:
                s = e.stat(follow_symlinks=False)
                entries.append((e.name, s.st_size, s.st_mtime_ns, s.st_ctime_ns, s.st_ino))
    except OSError:
        return None
    return (st.st_ino, tuple(sorted(entries)))


def check_stored_library(path: Path) -> tuple[dict[str, Any], str]:
    """``ArtifactStore.put``'s ``check`` for library versions: the strict checks and one load
    (``trainer.selection.servable``); ``Invalid`` (422, naming the file and field) when refused."""
    try:
        checked = check_servable(path)
    except LibraryError as e:
        detail = {"file": getattr(e, "file", None), "field": getattr(e, "field", None)}
        raise Invalid(e.reason, code="invalid_artifact", detail=detail) from None
    return checked.manifest, checked.digest


@dataclass(frozen=True)
class StoredArtifact:
    digest: str
    path: Path
    manifest: dict[str, Any]
    size_bytes: int


class ArtifactStore:
    def __init__(self, root: Path, remote: ObjectStore | None = None) -> None:
        self.root = root
        self.remote = remote
        root.mkdir(parents=True, exist_ok=True)
        self._verified: LRUCache[str, tuple[Identity, dict[str, Any] | ArtifactCorrupted]] = (
            LRUCache(VERIFY_CACHE_SIZE)
        )
        # digest -> (monotonic time, why) of the last failed fetch, so that a bad version is not
        # downloaded again on every request; and one fetch per digest at a time
        self._unfetched: LRUCache[str, tuple[float, ArtifactCorrupted]] = LRUCache(
            VERIFY_CACHE_SIZE
        )
        self._fetch_locks: dict[str, threading.Lock] = {}
        self._locks_lock = threading.Lock()

    def path(self, digest: str) -> Path:
        """Where the version ``digest`` lives on this host; with a remote, fetched first when
        the cache lacks it (a failed fetch leaves it missing: ``verify`` and the loader say why)."""
        local = self._local(digest)
        if self.remote is not None and not local.exists():
            self._fetch(digest)
        return local

    def _local(self, digest: str) -> Path:
        if not DIGEST_RE.match(digest):
            raise ValueError(f"not a sha256 digest: {digest!r}")
        return self.root / digest

    def fetch_error(self, digest: str) -> ArtifactCorrupted | None:
        """Why the last fetch of ``digest`` from the remote failed (recently), if it did."""
        failed = self._unfetched.get(digest)
        return failed[1] if failed is not None else None

    # --- writing -----------------------------------------------------------------------------

    def open_staging(self) -> Staging:
        """A new staging directory, locked (``Staging.close`` removes it unless committed)."""
        return open_staging(self.root)

    @contextmanager
    def staging(self) -> Iterator[Staging]:
        st = self.open_staging()
        try:
            yield st
        finally:
            st.close()

    def put(
        self,
        src: Path,
        *,
        check: Check | None = None,
        before_rename: Callable[[Path], None] | None = None,
    ) -> StoredArtifact:
        """Verify ``src`` and copy it into the store (idempotent by digest).

        Raises ``Invalid`` when ``src`` is not a valid artifact (bad manifest or checksums) or
        ``check`` (run on the stored bytes: the copy, or the copy already there) refuses it.
        ``before_rename`` is a test hook called with the finished staging directory. With a
        remote, the version is published before this returns, also when the local copy was
        there already (its writer may have been killed before publishing it).
        """
        try:
            manifest, digest = verify_library(src)
        except LibraryError as e:
            raise Invalid(e.reason, code="invalid_artifact") from None
        dest = self._local(digest)
        if dest.exists() and self._intact(digest):
            if check is not None:
                check(dest)
            return self._publish(StoredArtifact(digest, dest, manifest, _size(dest, manifest)))
        with self.staging() as st:
            for name in [MANIFEST, *manifest["files"]]:
                copy_file(src / name, st.path / name)
            fsync_dir(st.path)
            try:
                manifest, copied = (check or verify_library)(st.path)
            except LibraryError as e:
                raise Invalid(e.reason, code="invalid_artifact") from None
            if copied != digest:
                raise Invalid("the library changed while it was copied", code="invalid_artifact")
            return self.commit(st, manifest, digest, before_rename=before_rename)

    def commit(
        self,
        st: Staging,
        manifest: dict[str, Any],
        digest: str,
        *,
        before_rename: Callable[[Path], None] | None = None,
    ) -> StoredArtifact:
        """Rename the verified staging dir ``st`` into place as ``digest``; when an intact copy
        is there already it is kept (and ``st`` removed); a corrupted one is moved aside. With a
        remote, the version is published before this returns."""
        dest = self._commit_local(st, digest, before_rename)
        return self._publish(StoredArtifact(digest, dest, manifest, _size(dest, manifest)))

    def _publish(self, stored: StoredArtifact) -> StoredArtifact:
        if self.remote is not None:
            self.remote.publish(stored.digest, stored.path, stored.manifest)
            self._unfetched.discard(stored.digest)
        return stored

    def _commit_local(
        self, st: Staging, digest: str, before_rename: Callable[[Path], None] | None = None
    ) -> Path:
        """``commit`` in the local directory: the path of the version's intact copy."""
        dest = self._local(digest)
        if dest.exists():
            if self._intact(digest):
                return dest
            aside = self.root / f".corrupt-{digest}-{uuid.uuid4().hex[:8]}"
            log.warning("artifact %s is corrupted; replacing it with a good copy", digest[:12])
            os.rename(dest, aside)
        st.drop_lock_file()
        if before_rename is not None:
            before_rename(st.path)
        try:
            os.rename(st.path, dest)
        except OSError:
            # Someone else stored the same digest first (rename onto a non-empty dir fails).
            if not (dest.exists() and self._intact(digest)):
                raise
            return dest
        st.committed = True
        fsync_dir(self.root)
        return dest

    def _intact(self, digest: str) -> bool:
        try:
            self.verify(digest)
        except ArtifactCorrupted:
            return False
        return True

    # --- the remote --------------------------------------------------------------------------

    def _fetch(self, digest: str) -> None:
        assert self.remote is not None
        with self._locks_lock:
            lock = self._fetch_locks.setdefault(digest, threading.Lock())
        with lock:
            failed = self._unfetched.get(digest)
            if self._local(digest).exists() or (
                failed is not None and time.monotonic() - failed[0] < FETCH_RETRY_S
            ):
                return
            try:
                self._download(digest)
            except ArtifactCorrupted as e:
                log.warning("cannot fetch artifact %s: %s", digest[:12], e.message)
                self._unfetched.put(digest, (time.monotonic(), e))
                return
            self._unfetched.discard(digest)

    def _download(self, digest: str) -> None:
        assert self.remote is not None
        with self.staging() as st:
            if not self.remote.download(digest, st.path):
                raise corrupted(digest, f"it is missing from {self.remote.url}")
            fsync_dir(st.path)
            problem = None
            try:
                manifest, actual = verify_library(st.path)
                if actual != digest:
                    problem = "its manifest.json in object storage was replaced"
            except LibraryError as e:
                problem = f"its copy in object storage is corrupted or incomplete: {e.reason}"
            if problem is not None:
                self.remote.mark_corrupted(digest, problem)
                raise corrupted(digest, problem)
            self._commit_local(st, digest)
        log.info("fetched artifact %s from %s", digest[:12], self.remote.url)

    # --- reading -----------------------------------------------------------------------------

    def verify(self, digest: str) -> dict[str, Any]:
        """Every checksum of a stored version (409 ``artifact_corrupted`` if any is wrong);
        cached by the files' identity, so only a changed artifact is hashed again. With a
        remote, a version the cache lacks is fetched first."""
        path = self.path(digest)
        ident = identity(path)
        if ident is None and (failed := self.fetch_error(digest)) is not None:
            raise failed
        cached = self._verified.get(digest)
        if cached is None or cached[0] != ident:
            cached = (ident, self._verify(digest, path))
            self._verified.put(digest, cached)
        result = cached[1]
        if isinstance(result, ArtifactCorrupted):
            raise corrupted(digest, result.message)
        return result

    @staticmethod
    def _verify(digest: str, path: Path) -> dict[str, Any] | ArtifactCorrupted:
        try:
            manifest, actual = verify_library(path)
        except LibraryError as e:
            return corrupted(digest, f"the artifact is corrupted or missing: {e.reason}")
        if actual != digest:
            return corrupted(digest, "the artifact's manifest.json was replaced")
        return manifest

    # --- clean-up ----------------------------------------------------------------------------

    def cleanup(self, max_age_s: float = STALE_TMP_S) -> int:
        """Remove the staging directories of writers that are gone: at once when their lock is
        free, after ``max_age_s`` when they have none (older versions, or a crash between
        ``mkdir`` and taking the lock). Safe while other processes write to the store. With a
        remote, also the temporary keys of its publishes not written to for ``max_age_s``."""
        removed = remove_abandoned(self.root, max_age_s)
        if removed:
            log.info("removed %d abandoned artifact staging directories", removed)
        if self.remote is not None:
            with suppress(ServiceError):  # logged; the next clean-up tries again
                removed += self.remote.cleanup(max_age_s)
        return removed


def _size(path: Path, manifest: dict[str, Any]) -> int:
    return sum((path / n).stat().st_size for n in [MANIFEST, *manifest.get("files", {})])


def corrupted(digest: str, message: str) -> ArtifactCorrupted:
    return ArtifactCorrupted(
        f"the artifact of this library version cannot be used: {message}", detail={"digest": digest}
    )
