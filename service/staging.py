"""Staging directories of the artifact store: written privately, locked, cleaned up safely.

Each staging directory holds ``.lock``, exclusively flock-ed by its writer from before the
directory gets its ``.tmp-`` name until it is renamed or removed. So ``remove_abandoned`` (at
start-up, and after a failed registration) removes a ``.tmp-*`` directory at once when it can
take that lock (its writer is gone, whichever process on whichever host sharing the store it
was) and never while a writer holds it; only directories without a lock (written by older
versions) wait for the age threshold.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

TMP_PREFIX = ".tmp-"
NEW_PREFIX = ".new-"  # a staging dir before its lock is held (only a crash leaves one)
LOCK = ".lock"
STALE_TMP_S = 3600.0


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def copy_file(src: Path, dst: Path) -> None:
    with src.open("rb") as fi, dst.open("wb") as fo:
        shutil.copyfileobj(fi, fo, 1 << 20)
        fo.flush()
        os.fsync(fo.fileno())


@dataclass
class Staging:
    """A private directory in the store being written; ``fd`` holds the flock on its lock
    until ``close``, which removes the directory unless it was committed."""

    path: Path
    fd: int
    committed: bool = False
    closed: bool = False

    def drop_lock_file(self) -> None:
        """Remove the lock file (not part of the artifact); the flock stays held until close."""
        os.unlink(self.path / LOCK)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            if not self.committed:
                shutil.rmtree(self.path, ignore_errors=True)  # while still holding the lock
        finally:
            os.close(self.fd)


def open_staging(root: Path) -> Staging:
    """A new staging directory under ``root``, locked (``Staging.close`` removes it unless
    committed)."""
    uid = uuid.uuid4().hex
    born, path = root / f"{NEW_PREFIX}{uid}", root / f"{TMP_PREFIX}{uid}"
    born.mkdir()
    fd = -1
    try:
        fd = os.open(born / LOCK, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.rename(born, path)  # visible to cleanup only once its lock is held
    except BaseException:
        shutil.rmtree(born, ignore_errors=True)
        if fd >= 0:
            os.close(fd)
        raise
    return Staging(path, fd)


def remove_abandoned(root: Path, max_age_s: float) -> int:
    """Remove the staging directories under ``root`` whose writer is gone; how many."""
    removed = 0
    now = time.time()
    for p in list(root.iterdir()):
        try:
            if p.name.startswith(TMP_PREFIX) and p.is_dir() and not p.is_symlink():
                removed += _remove_if_abandoned(p, now - p.stat().st_mtime >= max_age_s)
            elif p.name.startswith(NEW_PREFIX) and now - p.stat().st_mtime >= max_age_s:
                shutil.rmtree(p, ignore_errors=True)
                removed += 1
        except FileNotFoundError:
            continue  # its writer finished meanwhile
    return removed


def _remove_if_abandoned(p: Path, stale: bool) -> int:
    try:
        fd = os.open(p / LOCK, os.O_RDWR | os.O_NOFOLLOW)
    except FileNotFoundError:
        if stale:
            shutil.rmtree(p, ignore_errors=True)
            return 1
        return 0
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return 0  # its writer is alive
        shutil.rmtree(p, ignore_errors=True)  # while holding the lock
        return 1
    finally:
        os.close(fd)
