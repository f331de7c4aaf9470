"""The library registry: names, immutable versions, tags, aliases.

A version is one artifact in the content-addressed store plus one row in ``library_versions``.
The artifact is stored (atomically) before the row is committed, so a crash at any point never
leaves a visible version without its bytes; an artifact without a row is simply unused and
is reused when the same content is registered again.

References: ``name`` = latest version, ``name@3`` = version 3, ``name:alias`` = the version the
alias points at (``name:latest`` = latest).
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import Select, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, contains_eager

from service.artifacts import ArtifactStore, StoredArtifact, check_stored_library
from service.db.base import to_read
from service.db.models import Alias, AliasEvent, Library, LibraryVersion
from service.errors import Conflict, Invalid, NotFound
from service.jsonsafe import json_safe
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

log = logging.getLogger(__name__)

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


def _alias_read(lib: Library, alias: Alias, version: int | None = None) -> AliasRead:
    v = alias.version.version if version is None else version
    ref = f"{lib.name}:{alias.name}"
    return to_read(AliasRead, alias, library=lib.name, alias=alias.name, version=v, ref=ref)


def list_aliases(session: Session, name: str, limit: int, cursor: str | None) -> Page[AliasRead]:
    lib = get_library(session, name)
    rows, nxt = paginate(
        session, select(Alias).where(Alias.library_id == lib.id), ALIASES_BY_NAME, cursor, limit
    )
    return Page(items=[_alias_read(lib, a) for a in rows], next_cursor=nxt)


def read_alias(session: Session, name: str, alias: str) -> AliasRead:
    lib = get_library(session, name)
    return _alias_read(lib, get_alias(session, lib, alias))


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


# --- writes --------------------------------------------------------------------------------


def update_library(session: Session, name: str, description: str) -> LibraryRead:
    lib = get_library(session, name)
    lib.description = description
    session.commit()
    return read_library(session, name)


def update_version(
    session: Session,
    name: str,
    version: int,
    *,
    tags: list[str] | None = None,
    add_tags: list[str] | None = None,
    remove_tags: list[str] | None = None,
    description: str | None = None,
) -> VersionRead:
    """Tags and description are the only mutable parts of a version."""
    lib = get_library(session, name)
    row = get_version(session, lib, version)
    new_tags = list(row.tags) if tags is None else list(dict.fromkeys(tags))
    for t in add_tags or []:
        if t not in new_tags:
            new_tags.append(t)
    drop = set(remove_tags or [])
    new_tags = [t for t in new_tags if t not in drop]
    if len(new_tags) > MAX_TAGS:
        raise Invalid(f"a version may have at most {MAX_TAGS} tags", code="too_many_tags")
    row.tags = new_tags
    if description is not None:
        row.description = description
    session.commit()
    return version_read(session, lib, row)


def set_alias(session: Session, name: str, alias: str, version: int) -> AliasRead:
    """Point ``name:alias`` at ``version`` (created if new); every move is logged."""
    check_alias(alias)
    lib = get_library(session, name)
    target = get_version(session, lib, version)
    for attempt in range(3):
        row = find_alias(session, lib, alias)
        if row is not None and row.version_id == target.id:
            return _alias_read(lib, row, target.version)
        previous = row.version.version if row is not None else None
        if row is None:
            row = Alias(library_id=lib.id, name=alias, version_id=target.id)
            session.add(row)
        else:
            row.version_id = target.id
        session.add(
            AliasEvent(
                library_id=lib.id, alias=alias, from_version=previous, to_version=target.version
            )
        )
        try:
            session.commit()
        except IntegrityError:
            session.rollback()  # a concurrent first set of the same alias: try again
            if attempt == 2:
                raise Conflict(f"alias {alias!r} is being changed concurrently") from None
            continue
        return _alias_read(lib, row, target.version)
    raise AssertionError("unreachable")


@dataclass(frozen=True)
class RegisteredVersion:
    library: str
    version: int
    digest: str
    created: bool
    row_id: int


def default_store() -> ArtifactStore:
    from service.config import Settings
    from service.object_store import remote_store

    settings = Settings()
    return ArtifactStore(settings.resolved_artifact_dir, remote_store(settings.artifact_url))


def register_version(
    session: Session,
    name: str,
    artifact_dir: str | Path,
    lineage: dict[str, Any] | None = None,
    *,
    store: ArtifactStore | None = None,
    tags: list[str] | None = None,
    description: str = "",
    alias: str | None = None,
) -> RegisteredVersion:
    """Register the library directory ``artifact_dir`` (a path this process trusts: the
    shipped default, a job's output) as the next version of ``name``.

    Checks it as every registration is checked (``trainer.library.check``: the schema, every
    tensor, one load; ``Invalid`` naming the file and field), copies it into the
    content-addressed store (atomic), then commits the version row (``record_version``).
    Requests never reach this with a path of theirs: see ``service.intake``. ``store``
    defaults to the store configured by the environment (SKILLMATCH_ARTIFACT_DIR /
    SKILLMATCH_DATA_DIR, SKILLMATCH_ARTIFACT_URL). Commits the session.
    """
    check_name(name)
    if alias is not None:
        check_alias(alias)
    store = store or default_store()
    stored = store.put(Path(artifact_dir), check=check_stored_library)
    return record_version(
        session, name, stored, lineage, tags=tags, description=description, alias=alias
    )


def record_version(
    session: Session,
    name: str,
    stored: StoredArtifact,
    lineage: dict[str, Any] | None = None,
    *,
    tags: list[str] | None = None,
    description: str = "",
    alias: str | None = None,
) -> RegisteredVersion:
    """Commit the version row of an artifact already in the store. Idempotent: content
    already registered under ``name`` returns that version (``created=False``; lineage, tags
    and description of the existing row are kept). The library is created on its first
    version. Commits the session."""
    check_name(name)
    if alias is not None:
        check_alias(alias)
    result: RegisteredVersion | None = None
    for attempt in range(5):
        try:
            result = _insert_version(
                session,
                name,
                stored.digest,
                stored.manifest,
                stored.size_bytes,
                lineage,
                tags or [],
                description,
            )
            break
        except IntegrityError:
            session.rollback()  # a concurrent registration won a race; look again
            if attempt == 4:
                raise Conflict(f"library {name!r} is being registered concurrently") from None
    assert result is not None
    if alias is not None:
        set_alias(session, name, alias, result.version)
    if result.created:
        log.info("registered %s@%d (%s)", name, result.version, result.digest[:12])
    return result


def _insert_version(
    session: Session,
    name: str,
    digest: str,
    manifest: dict[str, Any],
    size: int,
    lineage: dict[str, Any] | None,
    tags: list[str],
    description: str,
) -> RegisteredVersion:
    lib = session.scalar(select(Library).where(Library.name == name))
    if lib is None:
        lib = Library(name=name, description="")
        session.add(lib)
        session.flush()
    else:
        if session.get_bind().dialect.name == "postgresql":
            session.execute(select(Library.id).where(Library.id == lib.id).with_for_update())
    existing = session.scalar(
        select(LibraryVersion).where(
            LibraryVersion.library_id == lib.id, LibraryVersion.digest == digest
        )
    )
    if existing is not None:
        session.commit()
        return RegisteredVersion(name, existing.version, digest, False, existing.id)
    latest = (
        session.scalar(
            select(func.max(LibraryVersion.version)).where(LibraryVersion.library_id == lib.id)
        )
        or 0
    )
    row = LibraryVersion(
        library_id=lib.id,
        version=latest + 1,
        digest=digest,
        env=str(manifest.get("env", "")),
        algo=str(manifest.get("algo", "")),
        skill_dim=int(manifest.get("skill_dim", 0)),
        size_bytes=size,
        manifest=json_safe(manifest),
        lineage=json_safe(lineage) if lineage is not None else None,
        tags=list(dict.fromkeys(tags))[:MAX_TAGS],
        description=description,
    )
    session.add(row)
    session.commit()
    return RegisteredVersion(name, row.version, digest, True, row.id)
