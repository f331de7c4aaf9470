"""Safe extraction of an uploaded library archive: a tar file, plain or gzip-compressed.

The archive is read as a stream, member by member, and nothing in it decides where a byte is
written: each member must be a regular file (no symlink, hard link, device, fifo or sparse
file) whose name is one plain file name, optionally below one leading directory (what
``tar -czf lib.tgz lib/`` writes); an absolute name or a ``..`` is refused, as is a second
member of the same name. Files are created with ``O_EXCL | O_NOFOLLOW`` in the staging
directory only. The files' count and total size are capped, and so is everything read from
the decompressed stream (headers included), so neither a gzip bomb nor a huge pax header can
make the server read or hold more than the caps.
"""

from __future__ import annotations

import gzip
import os
import re
import tarfile
import zlib
from pathlib import Path
from typing import IO, Any, cast

from service.errors import Invalid, ServiceError

GZIP_MAGIC = b"\x1f\x8b"
FILE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
# A pax or GNU long-name header; real ones hold a few hundred bytes.
MAX_META_BYTES = 64 << 10
_META_TYPES = {
    tarfile.XHDTYPE,
    tarfile.XGLTYPE,
    tarfile.SOLARIS_XHDTYPE,
    tarfile.GNUTYPE_LONGNAME,
    tarfile.GNUTYPE_LONGLINK,
}
CHUNK = 1 << 20


def too_large(what: str, limit: int) -> ServiceError:
    return ServiceError(
        f"{what} exceeds the limit of {limit} bytes",
        code="payload_too_large",
        status_code=413,
        detail={"max_bytes": limit},
    )


def refused(message: str, member: str | None = None) -> Invalid:
    return Invalid(message, code="invalid_archive", detail={"member": member})


class _Expanded(Exception):
    """More decompressed bytes than the archive's files may add up to."""


class _Bounded:
    """A read-only stream that raises ``_Expanded`` past ``limit`` bytes."""

    def __init__(self, inner: IO[bytes], limit: int) -> None:
        self.inner, self.left = inner, limit

    def read(self, n: int | None = -1) -> bytes:
        want = self.left + 1 if n is None or n < 0 else min(n, self.left + 1)
        data = self.inner.read(want)
        self.left -= len(data)
        if self.left < 0:
            raise _Expanded()
        return data


class _Member(tarfile.TarInfo):
    """Refuses an extended header (pax, GNU long name) over ``MAX_META_BYTES`` before tarfile
    reads it into memory."""

    def _proc_member(self, tar: tarfile.TarFile) -> Any:
        if self.type in _META_TYPES and self.size > MAX_META_BYTES:
            raise tarfile.HeaderError(f"an extended header of {self.size} bytes")
        return getattr(super(), "_proc_member")(tar)  # noqa: B009 - private in the stubs


def _kind(m: tarfile.TarInfo) -> str:
    if m.issym():
        return "a symlink"
    if m.islnk():
        return "a hard link"
    if m.ischr() or m.isblk():
        return "a device"
    if m.isfifo():
        return "a fifo"
    if m.issparse():
        return "a sparse file"
    return "not a regular file"


def _parts(name: str) -> list[str]:
    if name.startswith("/"):
        raise refused(f"archive member {name!r} has an absolute path", name)
    parts = [p for p in name.split("/") if p not in ("", ".")]
    if ".." in parts:
        raise refused(f"archive member {name!r} leaves the archive ('..')", name)
    return parts


class _Layout:
    """Where the library's files sit in the archive: all at the top level, or all in one
    directory (its name does not matter)."""

    def __init__(self) -> None:
        self.prefix: str | None = None
        self.flat: bool | None = None

    def directory(self, name: str, parts: list[str]) -> None:
        if len(parts) > 1:
            raise refused(f"archive member {name!r}: a library has no subdirectories", name)
        if parts:
            self._place(name, parts[0])

    def file(self, name: str, parts: list[str]) -> str:
        if not parts or len(parts) > 2:
            raise refused(f"archive member {name!r}: a library has no subdirectories", name)
        if len(parts) == 2:
            self._place(name, parts[0])
        elif self.prefix is not None:
            self._mixed(name)
        else:
            self.flat = True
        if not FILE_NAME.match(parts[-1]):
            raise refused(
                f"archive member {name!r}: a library file is named by letters, digits and "
                "'._-', not starting with a dot",
                name,
            )
        return parts[-1]

    def _place(self, name: str, prefix: str) -> None:
        if self.flat:
            self._mixed(name)
        if self.prefix not in (None, prefix):
            raise refused(f"archive member {name!r}: the files must be in one directory", name)
        self.prefix = prefix

    @staticmethod
    def _mixed(name: str) -> None:
        raise refused(
            f"archive member {name!r}: the files must all be at the top level or all in one "
            "directory",
            name,
        )


def _write(src: IO[bytes], path: Path, size: int) -> None:
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
    except FileExistsError:
        raise refused(f"{path.name} appears twice in the archive", path.name) from None
    with os.fdopen(fd, "wb") as out:
        left = size
        while left:
            chunk = src.read(min(left, CHUNK))
            if not chunk:
                raise tarfile.ReadError("unexpected end of data")
            out.write(chunk)
            left -= len(chunk)
        out.flush()
        os.fsync(out.fileno())


def extract(archive: Path, dest: Path, *, max_files: int, max_bytes: int) -> list[str]:
    """Extract the tar (or tar.gz) ``archive`` into the directory ``dest``: the names of the
    files written. ``Invalid`` (422) for an archive refused, ``ServiceError`` 413 past a cap."""
    names: list[str] = []
    layout, total, members = _Layout(), 0, 0
    # Headers, padding and the end blocks on top of the files' own bytes.
    budget = max_bytes + (max_files + 16) * (2 * MAX_META_BYTES + 2048) + 20480
    with archive.open("rb") as raw:
        compressed = raw.read(2) == GZIP_MAGIC
        raw.seek(0)
        stream: Any = gzip.GzipFile(fileobj=raw, mode="rb") if compressed else raw
        bounded = cast(IO[bytes], _Bounded(stream, budget))
        try:
            with tarfile.open(fileobj=bounded, mode="r|", tarinfo=_Member) as tar:
                for m in tar:
                    members += 1
                    if members > max_files + 16:
                        raise refused(f"the archive has more than {max_files} files")
                    parts = _parts(m.name)
                    if m.isdir():
                        layout.directory(m.name, parts)
                        continue
                    if not m.isreg() or m.issparse():
                        raise refused(
                            f"archive member {m.name!r} is {_kind(m)}: a library holds "
                            "regular files only",
                            m.name,
                        )
                    name = layout.file(m.name, parts)
                    if len(names) >= max_files:
                        raise refused(f"the archive has more than {max_files} files")
                    total += m.size
                    if total > max_bytes:
                        raise too_large("the files of the archive", max_bytes)
                    member = tar.extractfile(m)
                    assert member is not None  # a regular file
                    _write(member, dest / name, m.size)
                    names.append(name)
        except _Expanded:
            raise too_large("the decompressed archive", max_bytes) from None
        except (tarfile.TarError, EOFError, zlib.error, gzip.BadGzipFile) as e:
            raise refused(f"the body is not a valid tar archive (plain or gzip): {e}") from None
    if not names:
        raise refused("the archive holds no files")
    return names
