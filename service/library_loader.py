"""Stored libraries loaded, checked and cached by digest.

Every access re-checks the files' identity (size, mtime, ctime, inode) and checks them again
when it changed, so an artifact corrupted while the server runs is reported for that version
only. A version that fails to load is remembered the same way and answered with a 409 at once.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

from service.artifacts import ArtifactStore, Identity, corrupted, identity
from service.cache import LRUCache
from trainer.library.format import LibraryError, SkillLibrary
from trainer.selection.servable import check_servable

log = logging.getLogger(__name__)


@dataclass
class _Entry:
    """A load of one version: the library, or why it cannot be used, and the files' identity
    it was made from."""

    identity: Identity
    library: SkillLibrary | None = None
    error: str | None = None


class LibraryLoader:
    """Loads stored libraries, checked (``trainer.selection.servable``) and cached by digest; a
    version that fails is cached too, so every later call is a 409 at once."""

    def __init__(
        self,
        store: ArtifactStore,
        maxsize: int,
        on_hit: Callable[[], None] | None = None,
        on_miss: Callable[[], None] | None = None,
    ) -> None:
        self.store = store
        self._cache: LRUCache[str, _Entry] = LRUCache(maxsize, on_hit, on_miss)

    def get(self, digest: str) -> SkillLibrary:
        path = self.store.path(digest)
        ident = identity(path)
        if ident is None and (failed := self.store.fetch_error(digest)) is not None:
            raise failed
        cached = self._cache.get(digest)
        if cached is not None and cached.identity != ident:
            self._cache.discard(digest)  # changed on disk: check it again

        def load() -> _Entry:
            try:
                checked = check_servable(path)
            except LibraryError as e:
                log.warning("library version %s cannot be loaded: %s", digest[:12], e.reason)
                return _Entry(ident, error=e.reason)
            except Exception as e:  # noqa: BLE001 - whatever it is, it is this version's fault
                log.exception("library version %s cannot be loaded", digest[:12])
                return _Entry(ident, error=f"it cannot be loaded ({type(e).__name__})")
            if checked.digest != digest:
                return _Entry(ident, error="its manifest.json was replaced")
            return _Entry(ident, library=checked.library)

        entry, _ = self._cache.get_or_create(digest, load)
        if entry.library is None:
            raise corrupted(digest, entry.error or "it cannot be loaded")
        return entry.library
