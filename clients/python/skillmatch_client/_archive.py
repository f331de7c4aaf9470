"""A library directory packed as the tar archive ``POST /libraries/{name}/versions`` takes.

The archive holds ``manifest.json`` and the files the manifest lists, as regular files at its
top level (a symlink in the directory is packed as the file it points to: the server accepts
regular files only). It is written to an anonymous temporary file, and sent from there by a
body that reads the file again on every attempt, so a retried upload sends the same bytes.
"""

from __future__ import annotations

import json
import os
import tarfile
import tempfile
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import IO

import anyio

MANIFEST = "manifest.json"
CHUNK = 1 << 20
TAR = "application/x-tar"
GZIP = "application/gzip"


def library_files(path: str | os.PathLike[str]) -> list[str]:
    """What an upload of the library directory ``path`` holds: the manifest, then the files it
    lists. ``FileNotFoundError`` / ``ValueError`` when it is not a library directory."""
    root = Path(path)
    if not (root / MANIFEST).is_file():
        raise FileNotFoundError(f"{root}: no {MANIFEST}; not a skill library directory")
    try:
        manifest = json.loads((root / MANIFEST).read_bytes())
    except ValueError as e:
        raise ValueError(f"{root / MANIFEST} is not valid JSON: {e}") from None
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(files, dict):
        raise ValueError(f"{root / MANIFEST} lists no files")
    names = [str(n) for n in files]
    for n in names:
        if "/" in n or n.startswith(".") or not (root / n).is_file():
            raise FileNotFoundError(f"{root}: {n}, which the manifest lists, is not a file there")
    return [MANIFEST, *names]


def pack_library(path: str | os.PathLike[str], *, compress: bool = False) -> IO[bytes]:
    """The library directory ``path`` as a tar archive (gzip with ``compress``) in a temporary
    file, positioned at its start; close it when done."""
    root = Path(path)
    names = library_files(root)
    f = tempfile.TemporaryFile()  # noqa: SIM115 - returned open, for the caller to close
    try:
        with tarfile.open(fileobj=f, mode="w:gz" if compress else "w", dereference=True) as tar:
            for name in names:
                info = tar.gettarinfo(str(root / name), arcname=name)
                # Nothing about this machine's users goes along.
                info.uid = info.gid = 0
                info.uname = info.gname = ""
                info.mode = 0o644
                with (root / name).open("rb") as src:
                    tar.addfile(info, src)
        f.flush()
        f.seek(0)
    except BaseException:
        f.close()
        raise
    return f


def size_of(f: IO[bytes]) -> int:
    return os.fstat(f.fileno()).st_size


class FileBody:
    """A request body read from ``f`` from its start each time it is sent."""

    def __init__(self, f: IO[bytes]) -> None:
        self._f = f

    def __iter__(self) -> Iterator[bytes]:
        self._f.seek(0)
        while chunk := self._f.read(CHUNK):
            yield chunk


class AsyncFileBody:
    """:class:`FileBody` for the async client (reads in a worker thread)."""

    def __init__(self, f: IO[bytes]) -> None:
        self._f = f

    async def __aiter__(self) -> AsyncIterator[bytes]:
        self._f.seek(0)
        while chunk := await anyio.to_thread.run_sync(self._f.read, CHUNK):
            yield chunk
