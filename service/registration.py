"""Changes to the library registry: registering a version, moving an alias, editing tags and
descriptions. Every function commits the session.

The artifact is stored (atomically) before the version row is committed, so a crash at any
point never leaves a visible version without its bytes; an artifact without a row is simply
unused and is reused when the same content is registered again. Names, references, lookups and
reads are ``service.registry``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.artifacts import ArtifactStore, StoredArtifact, check_stored_library
from service.db.models import Alias, AliasEvent, Library, LibraryVersion
from service.errors import Conflict, Invalid
from service.jsonsafe import json_safe
from service.registry import (
    MAX_TAGS,
    alias_read,
    check_alias,
    check_name,
    find_alias,
    get_library,
    get_version,
    read_library,
    version_read,
)
from service.schemas import AliasRead, LibraryRead, VersionRead, VersionUpdate

log = logging.getLogger(__name__)


def update_library(session: Session, name: str, description: str) -> LibraryRead:
    lib = get_library(session, name)
    lib.description = description
    session.commit()
    return read_library(session, name)


def update_version(session: Session, name: str, version: int, change: VersionUpdate) -> VersionRead:
    """Apply ``change`` (tags replaced, added or removed; the description): tags and
    description are the only mutable parts of a version."""
    lib = get_library(session, name)
    row = get_version(session, lib, version)
    new_tags = list(row.tags) if change.tags is None else list(dict.fromkeys(change.tags))
    for t in change.add_tags:
        if t not in new_tags:
            new_tags.append(t)
    drop = set(change.remove_tags)
    new_tags = [t for t in new_tags if t not in drop]
    if len(new_tags) > MAX_TAGS:
        raise Invalid(f"a version may have at most {MAX_TAGS} tags", code="too_many_tags")
    row.tags = new_tags
    if change.description is not None:
        row.description = change.description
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
            return alias_read(lib, row, target.version)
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
        return alias_read(lib, row, target.version)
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
            result = _insert_version(session, name, stored, lineage, tags or [], description)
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
    stored: StoredArtifact,
    lineage: dict[str, Any] | None,
    tags: list[str],
    description: str,
) -> RegisteredVersion:
    digest, manifest = stored.digest, stored.manifest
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
        size_bytes=stored.size_bytes,
        manifest=json_safe(manifest),
        lineage=json_safe(lineage) if lineage is not None else None,
        tags=list(dict.fromkeys(tags))[:MAX_TAGS],
        description=description,
    )
    session.add(row)
    session.commit()
    return RegisteredVersion(name, row.version, digest, True, row.id)
