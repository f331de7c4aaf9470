"""Content-addressed artifact store: ``<artifact_dir>/<digest>/`` holds one library version.

``digest`` is the sha256 of the version's manifest.json. A version is copied into a temporary
directory inside the store, fsynced, verified, then renamed into place (atomic on POSIX), so a
crash mid-copy leaves only a ``.tmp-*`` directory that is never visible as a version and is
removed later. Loaded libraries are cached by digest; every access re-checks the files' sizes
and mtimes and verifies the checksums again when they changed, so an artifact corrupted while
the server runs is reported for that version only.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from service.cache import LRUCache
from service.errors import ArtifactCorrupted, Invalid
from trainer.library import (
    MANIFEST,
    LibraryError,
    LibraryIntegrityError,
    SkillLibrary,
    load_library,
    verify_library,
)

log = logging.getLogger(__name__)

DIGEST_RE = re.compile(r"^[0-9a-f]{64}$")
TMP_PREFIX = ".tmp-"
STALE_TMP_S = 3600.0


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _copy_file(src: Path, dst: Path) -> None:
    with src.open("rb") as fi, dst.open("wb") as fo:
        shutil.copyfileobj(fi, fo, 1 << 20)
        fo.flush()
        os.fsync(fo.fileno())


@dataclass(frozen=True)
class StoredArtifact:
    digest: str
    path: Path
    manifest: dict[str, Any]
    size_bytes: int


class ArtifactStore:
    def __init__(self, root: Path) -> None:
        self.root = root
        root.mkdir(parents=True, exist_ok=True)

    def path(self, digest: str) -> Path:
        if not DIGEST_RE.match(digest):
            raise ValueError(f"not a sha256 digest: {digest!r}")
        return self.root / digest

    def put(
        self, src: Path, *, before_rename: Callable[[Path], None] | None = None
    ) -> StoredArtifact:
        """Verify ``src`` and copy it into the store (idempotent by digest).

        Raises ``Invalid`` when ``src`` is not a valid library (bad manifest or checksums).
        ``before_rename`` is a test hook called with the finished temp directory.
        """
        try:
            manifest, digest = verify_library(src)
        except LibraryError as e:
            raise Invalid(str(e), code="invalid_artifact") from None
        dest = self.path(digest)
        if dest.exists():
            try:
                verify_library(dest)
                return StoredArtifact(digest, dest, manifest, _size(dest, manifest))
            except LibraryError as e:
                # A corrupted copy: move it aside and store the good bytes again (heals it).
                aside = self.root / f".corrupt-{digest}-{uuid.uuid4().hex[:8]}"
                log.warning("artifact %s is corrupted (%s); replacing it from %s", digest, e, src)
                os.rename(dest, aside)
        tmp = self.root / f"{TMP_PREFIX}{digest[:12]}-{uuid.uuid4().hex}"
        tmp.mkdir()
        try:
            for name in [MANIFEST, *manifest["files"]]:
                _copy_file(src / name, tmp / name)
            _fsync_dir(tmp)
            _, copied = verify_library(tmp)
            if copied != digest:
                raise Invalid(f"{src} changed while it was being copied", code="invalid_artifact")
            if before_rename is not None:
                before_rename(tmp)
            try:
                os.rename(tmp, dest)
            except OSError:
                # Someone else stored the same digest first (rename onto a non-empty dir fails).
                if dest.exists():
                    verify_library(dest)
                    shutil.rmtree(tmp, ignore_errors=True)
                else:
                    raise
            _fsync_dir(self.root)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return StoredArtifact(digest, dest, manifest, _size(dest, manifest))

    def verify(self, digest: str) -> dict[str, Any]:
        path = self.path(digest)
        try:
            manifest, actual = verify_library(path)
        except LibraryError as e:
            raise _corrupted(digest, e) from None
        if actual != digest:
            raise _corrupted(
                digest, LibraryIntegrityError(f"{path}: manifest.json has digest {actual[:12]}…")
            )
        return manifest

    def cleanup(self, max_age_s: float = STALE_TMP_S) -> int:
        """Remove temp directories of interrupted copies older than ``max_age_s``."""
        removed = 0
        now = time.time()
        for p in self.root.glob(f"{TMP_PREFIX}*"):
            try:
                if now - p.stat().st_mtime >= max_age_s:
                    shutil.rmtree(p, ignore_errors=True)
                    removed += 1
            except FileNotFoundError:
                continue
        if removed:
            log.info("removed %d interrupted artifact copies from %s", removed, self.root)
        return removed


def _size(path: Path, manifest: dict[str, Any]) -> int:
    return sum((path / n).stat().st_size for n in [MANIFEST, *manifest.get("files", {})])


def _corrupted(digest: str, err: Exception) -> ArtifactCorrupted:
    return ArtifactCorrupted(
        f"the artifact of this library version is corrupted or missing: {err}",
        detail={"digest": digest},
    )


def _signature(path: Path, files: list[str]) -> tuple[tuple[str, int, int], ...]:
    out = []
    for name in [MANIFEST, *files]:
        st = (path / name).stat()
        out.append((name, st.st_size, st.st_mtime_ns))
    return tuple(out)


@dataclass
class _Loaded:
    library: SkillLibrary
    signature: tuple[tuple[str, int, int], ...]


class LibraryLoader:
    """Loads verified libraries from the store, cached by digest."""

    def __init__(
        self,
        store: ArtifactStore,
        maxsize: int,
        on_hit: Callable[[], None] | None = None,
        on_miss: Callable[[], None] | None = None,
    ) -> None:
        self.store = store
        self._cache: LRUCache[str, _Loaded] = LRUCache(maxsize, on_hit, on_miss)

    def get(self, digest: str) -> SkillLibrary:
        path = self.store.path(digest)
        cached = self._cache.get(digest)
        if cached is not None:
            try:
                sig = _signature(path, list(cached.library.manifest["files"]))
            except OSError as e:
                self._cache.discard(digest)
                raise _corrupted(digest, e) from None
            if sig == cached.signature:
                loaded, _ = self._cache.get_or_create(digest, lambda: cached)
                return loaded.library
            self._cache.discard(digest)  # changed on disk: verify again

        def load() -> _Loaded:
            try:
                lib = load_library(path)
            except LibraryError as e:
                raise _corrupted(digest, e) from None
            if lib.digest != digest:
                raise _corrupted(digest, LibraryIntegrityError("manifest.json was replaced"))
            return _Loaded(lib, _signature(path, list(lib.manifest["files"])))

        loaded, _ = self._cache.get_or_create(digest, load)
        return loaded.library
