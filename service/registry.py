"""The library registry, read side: names, references, lookups and the read models.

A version is one artifact in the content-addressed store plus one row in ``library_versions``;
what changes the registry (registering a version, moving an alias, editing tags and
descriptions) is ``service.registration``.

References: ``name`` = latest version, ``name@3`` = version 3, ``name:alias`` = the version the
alias points at (``name:latest`` = latest).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from sqlalchemy import Select, func, select
from sqlalchemy.orm import Session, contains_eager

from service.db.base import to_read
from service.db.models import Alias, AliasEvent, Library, LibraryVersion
from service.errors import Invalid, NotFound
from service.pagination import Keyset, paginate
from service.schemas import (
    ALIAS_PATTERN,
    NAME_PATTERN,
    AliasEventRead,
    AliasRead,
    LibraryRead,
    Page,
    VersionRead,
)

_NAME = re.compile(NAME_PATTERN)
_ALIAS = re.compile(ALIAS_PATTERN)
_REF = re.compile(r"^(?P<name>[^@:]+)(?:@(?P<version>[0-9]{1,9})|:(?P<alias>[^@:]+))?$")
LATEST = "latest"
MAX_TAGS = 32

# The order of each list (and what its cursors hold).
LIBRARIES_BY_NAME = Keyset((Library.name,))
VERSIONS_NEWEST_FIRST = Keyset((LibraryVersion.version,), descending=True, kind=int)
ALIASES_BY_NAME = Keyset((Alias.name,))
ALIAS_EVENTS_NEWEST_FIRST = Keyset((AliasEvent.id,), descending=True, kind=int)


def check_name(name: str) -> str:
    if not _NAME.match(name):
        raise Invalid(
            f"invalid library name {name!r}: use 1-64 of a-z 0-9 . _ - "
            "(starting with a letter or digit)",
            code="invalid_name",
        )
    return name


def check_alias(alias: str) -> str:
    if not _ALIAS.match(alias):
        raise Invalid(
            f"invalid alias {alias!r}: use 1-32 of a-z 0-9 . _ - (starting with a letter)",
            code="invalid_alias",
        )
    if alias == LATEST:
        raise Invalid(
            "'latest' is reserved: it always means the newest version", code="invalid_alias"
        )
    return alias


@dataclass(frozen=True)
class Ref:
    name: str
    version: int | None = None
    alias: str | None = None

    def __str__(self) -> str:
        if self.version is not None:
            return f"{self.name}@{self.version}"
        if self.alias is not None:
            return f"{self.name}:{self.alias}"
        return self.name


def parse_ref(ref: str) -> Ref:
    m = _REF.match(ref.strip())
    if not m or not _NAME.match(m["name"]) or (m["alias"] and not _ALIAS.match(m["alias"])):
        raise Invalid(
            f"invalid library reference {ref!r}: use 'name', 'name@3' or 'name:alias'",
            code="invalid_reference",
        )
    return Ref(m["name"], int(m["version"]) if m["version"] else None, m["alias"])


# --- lookups -------------------------------------------------------------------------------


def get_library(session: Session, name: str) -> Library:
    lib = session.scalar(select(Library).where(Library.name == name))
    if lib is None:
        raise NotFound(f"library {name!r} does not exist", code="library_not_found")
    return lib


def get_version(session: Session, lib: Library, version: int) -> LibraryVersion:
    row = session.scalar(
        select(LibraryVersion).where(
            LibraryVersion.library_id == lib.id, LibraryVersion.version == version
        )
    )
    if row is None:
        raise NotFound(f"library {lib.name!r} has no version {version}", code="version_not_found")
    return row


def _versions_of(lib: Library) -> Select[LibraryVersion]:
    return select(LibraryVersion).where(LibraryVersion.library_id == lib.id)


def newest_versions(session: Session, lib: Library, limit: int) -> list[LibraryVersion]:
    """The ``limit`` newest versions of ``lib``, newest first."""
    q = _versions_of(lib).order_by(*VERSIONS_NEWEST_FIRST.order()).limit(limit)
    return list(session.scalars(q))


def latest_version(session: Session, lib: Library) -> LibraryVersion:
    rows = newest_versions(session, lib, 1)
    if not rows:
        raise NotFound(f"library {lib.name!r} has no versions", code="version_not_found")
    return rows[0]


def find_alias(session: Session, lib: Library, alias: str) -> Alias | None:
    return session.scalar(select(Alias).where(Alias.library_id == lib.id, Alias.name == alias))


def get_alias(session: Session, lib: Library, alias: str) -> Alias:
    row = find_alias(session, lib, alias)
    if row is None:
        raise NotFound(f"library {lib.name!r} has no alias {alias!r}", code="alias_not_found")
    return row


def resolve(session: Session, ref: str | Ref) -> LibraryVersion:
    """The one immutable version a reference names, its library loaded with it.

    One query on every /select; only a reference that names nothing takes the step-by-step
    path, which says which part is missing."""
    r = parse_ref(ref) if isinstance(ref, str) else ref
    q = (
        select(LibraryVersion)
        .join(Library, LibraryVersion.library_id == Library.id)
        .where(Library.name == r.name)
        .options(contains_eager(LibraryVersion.library))
    )
    if r.version is not None:
        q = q.where(LibraryVersion.version == r.version)
    elif r.alias is None or r.alias == LATEST:
        q = q.order_by(*VERSIONS_NEWEST_FIRST.order()).limit(1)
    else:
        q = q.join(Alias, Alias.version_id == LibraryVersion.id).where(
            Alias.library_id == Library.id, Alias.name == r.alias
        )
    found = session.scalar(q)
    return found if found is not None else _resolve_stepwise(session, r)


def _resolve_stepwise(session: Session, r: Ref) -> LibraryVersion:
    lib = get_library(session, r.name)
    if r.version is not None:
        return get_version(session, lib, r.version)
    if r.alias is None or r.alias == LATEST:
        return latest_version(session, lib)
    return get_alias(session, lib, r.alias).version


# --- reads ---------------------------------------------------------------------------------


def library_reads(session: Session, libs: list[Library]) -> list[LibraryRead]:
    ids = [lib.id for lib in libs]
    stats: dict[int, tuple[int, int]] = {}
    aliases: dict[int, dict[str, int]] = {i: {} for i in ids}
    if ids:
        q = (
            select(LibraryVersion.library_id, func.max(LibraryVersion.version), func.count())
            .where(LibraryVersion.library_id.in_(ids))
            .group_by(LibraryVersion.library_id)
        )
        for lib_id, latest, count in session.execute(q):
            stats[lib_id] = (latest, count)
        aq = (
            select(Alias.library_id, Alias.name, LibraryVersion.version)
            .join(LibraryVersion, Alias.version_id == LibraryVersion.id)
            .where(Alias.library_id.in_(ids))
            .order_by(Alias.name)
        )
        for lib_id, alias, version in session.execute(aq):
            aliases[lib_id][alias] = version
    return [
        to_read(
            LibraryRead,
            lib,
            latest_version=stats.get(lib.id, (None, 0))[0],
            version_count=stats.get(lib.id, (None, 0))[1],
            aliases=aliases[lib.id],
        )
        for lib in libs
    ]


def read_library(session: Session, name: str) -> LibraryRead:
    return library_reads(session, [get_library(session, name)])[0]


def list_libraries(session: Session, limit: int, cursor: str | None) -> Page[LibraryRead]:
    libs, nxt = paginate(session, select(Library), LIBRARIES_BY_NAME, cursor, limit)
    return Page(items=library_reads(session, libs), next_cursor=nxt)


def version_read(session: Session, lib: Library, row: LibraryVersion) -> VersionRead:
    names = list(
        session.scalars(select(Alias.name).where(Alias.version_id == row.id).order_by(Alias.name))
    )
    return to_read(
        VersionRead, row, library=lib.name, ref=f"{lib.name}@{row.version}", aliases=names
    )


def read_version(session: Session, name: str, version: int) -> VersionRead:
    lib = get_library(session, name)
    return version_read(session, lib, get_version(session, lib, version))


def list_versions(session: Session, name: str, limit: int, cursor: str | None) -> Page[VersionRead]:
    """Versions of a library, newest first."""
    lib = get_library(session, name)
    rows, nxt = paginate(session, _versions_of(lib), VERSIONS_NEWEST_FIRST, cursor, limit)
    return Page(items=[version_read(session, lib, r) for r in rows], next_cursor=nxt)


def alias_read(lib: Library, alias: Alias, version: int | None = None) -> AliasRead:
    v = alias.version.version if version is None else version
    ref = f"{lib.name}:{alias.name}"
    return to_read(AliasRead, alias, library=lib.name, alias=alias.name, version=v, ref=ref)


def list_aliases(session: Session, name: str, limit: int, cursor: str | None) -> Page[AliasRead]:
    lib = get_library(session, name)
    rows, nxt = paginate(
        session, select(Alias).where(Alias.library_id == lib.id), ALIASES_BY_NAME, cursor, limit
    )
    return Page(items=[alias_read(lib, a) for a in rows], next_cursor=nxt)


def read_alias(session: Session, name: str, alias: str) -> AliasRead:
    lib = get_library(session, name)
    return alias_read(lib, get_alias(session, lib, alias))


def alias_history(
    session: Session, name: str, alias: str | None, limit: int, cursor: str | None
) -> Page[AliasEventRead]:
    """Alias moves, newest first (all aliases of the library when ``alias`` is None)."""
    lib = get_library(session, name)
    q = select(AliasEvent).where(AliasEvent.library_id == lib.id)
    if alias is not None:
        q = q.where(AliasEvent.alias == alias)
    rows, nxt = paginate(session, q, ALIAS_EVENTS_NEWEST_FIRST, cursor, limit)
    return Page(items=[to_read(AliasEventRead, e) for e in rows], next_cursor=nxt)
