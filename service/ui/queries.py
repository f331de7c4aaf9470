"""The database reads of the pages: library search, a library's history and lineage, a
version's files, selections with their library, a job's events. Each list is keyset-paginated
(``service.pagination``), so a page costs the same with 10 rows or 100,000."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import String, and_, cast, func, or_, select
from sqlalchemy.orm import Session, joinedload

from service import registry
from service.artifacts import ArtifactStore
from service.db.models import AliasEvent, Library, LibraryVersion, Selection
from service.jobs.models import Job, JobEvent
from service.pagination import paginate
from service.schemas import LibraryRead
from service.selection_reads import SELECTIONS_NEWEST_FIRST

MAX_CURVE_POINTS = 4000
MAX_PARENTS = 8


def _like(text: str) -> str:
    escaped = text.lower().replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_")
    return f"%{escaped}%"


@dataclass(frozen=True)
class LibraryRow:
    """One row of the library list: the library and its latest version's facts."""

    read: LibraryRead
    env: str
    algo: str
    skill_dim: int | None
    tags: list[str]


def search_libraries(
    session: Session,
    q: str | None,
    env: str | None,
    algo: str | None,
    limit: int,
    cursor: str | None,
) -> tuple[list[LibraryRow], str | None]:
    """Libraries by name whose name or a version's tag contains ``q`` (case-insensitive),
    with a version of ``env`` / ``algo``; one page and the next page's cursor."""
    query = select(Library)
    if q:
        pattern = _like(q.strip())
        tagged = select(LibraryVersion.library_id).where(
            func.lower(cast(LibraryVersion.tags, String)).like(pattern, escape="\\")
        )
        query = query.where(or_(Library.name.like(pattern, escape="\\"), Library.id.in_(tagged)))
    for column, value in ((LibraryVersion.env, env), (LibraryVersion.algo, algo)):
        if value:
            query = query.where(
                Library.id.in_(select(LibraryVersion.library_id).where(column == value))
            )
    libs, nxt = paginate(session, query, registry.LIBRARIES_BY_NAME, cursor, limit)
    reads = registry.library_reads(session, libs)
    latest = latest_versions(
        session, [(lib.id, r.latest_version) for lib, r in zip(libs, reads, strict=True)]
    )
    rows = []
    for lib, read in zip(libs, reads, strict=True):
        v = latest.get(lib.id)
        rows.append(
            LibraryRow(
                read,
                v.env if v else "—",
                v.algo if v else "—",
                v.skill_dim if v else None,
                list(v.tags) if v else [],
            )
        )
    return rows, nxt


def latest_versions(
    session: Session, pairs: list[tuple[int, int | None]]
) -> dict[int, LibraryVersion]:
    """The version rows (library id, version number) of ``pairs``, by library id."""
    wanted = [and_(LibraryVersion.library_id == i, LibraryVersion.version == v) for i, v in pairs]
    wanted = [w for w, (_, v) in zip(wanted, pairs, strict=True) if v is not None]
    if not wanted:
        return {}
    rows = session.scalars(select(LibraryVersion).where(or_(*wanted)))
    return {r.library_id: r for r in rows}


def facet_values(session: Session) -> dict[str, list[str]]:
    """The envs and algos some version has (the filters' choices)."""
    return {
        "envs": list(session.scalars(select(LibraryVersion.env).distinct().order_by("env"))),
        "algos": list(session.scalars(select(LibraryVersion.algo).distinct().order_by("algo"))),
    }


# --- one library ------------------------------------------------------------------------------


@dataclass
class Lineage:
    """Where a version came from: the job that produced it and its parent version."""

    job_id: str | None = None
    job_kind: str | None = None
    job_exists: bool = False
    parent_digest: str | None = None
    parent_ref: str | None = None  # name@version when the parent is registered here
    parent_name: str | None = None
    parent_version: int | None = None
    notes: list[str] = field(default_factory=list)


def _parent_digest(row: LibraryVersion) -> str | None:
    lineage = row.lineage or {}
    parent = lineage.get("parent")
    if isinstance(parent, dict) and isinstance(parent.get("digest"), str):
        return str(parent["digest"])
    mparent = (row.manifest or {}).get("parent")
    if isinstance(mparent, dict) and isinstance(mparent.get("digest"), str):
        return str(mparent["digest"])
    return None


def lineages(session: Session, rows: list[LibraryVersion]) -> dict[int, Lineage]:
    """The lineage of each version row (by row id), in three queries."""
    out: dict[int, Lineage] = {}
    for r in rows:
        lineage = r.lineage or {}
        job_id = lineage.get("job_id")
        item = Lineage(
            job_id=str(job_id) if job_id else None,
            job_kind=str(lineage.get("kind")) if lineage.get("kind") else None,
            parent_digest=_parent_digest(r),
        )
        for key in ("run", "source", "note"):
            if key in lineage:
                item.notes.append(f"{key}: {lineage[key]}")
        out[r.id] = item
    job_ids = {x.job_id for x in out.values() if x.job_id}
    if job_ids:
        found = set(session.scalars(select(Job.id).where(Job.id.in_(job_ids))))
        for x in out.values():
            x.job_exists = x.job_id in found
    digests = {x.parent_digest for x in out.values() if x.parent_digest}
    if digests:
        q = (
            select(LibraryVersion.digest, Library.name, LibraryVersion.version)
            .join(Library, Library.id == LibraryVersion.library_id)
            .where(LibraryVersion.digest.in_(digests))
            .order_by(LibraryVersion.id)
        )
        refs: dict[str, tuple[str, int]] = {}
        for digest, name, version in session.execute(q):
            refs.setdefault(digest, (name, version))
        for x in out.values():
            if x.parent_digest in refs:
                x.parent_name, x.parent_version = refs[x.parent_digest]
                x.parent_ref = f"{x.parent_name}@{x.parent_version}"
    return out


def version_page(
    session: Session, lib: Library, cursor: str | None, limit: int
) -> tuple[list[LibraryVersion], str | None]:
    """A library's versions, newest first."""
    query = select(LibraryVersion).where(LibraryVersion.library_id == lib.id)
    return paginate(session, query, registry.VERSIONS_NEWEST_FIRST, cursor, limit)


def alias_events(session: Session, lib: Library, limit: int = 100) -> list[AliasEvent]:
    """The latest alias moves of a library, newest first."""
    q = (
        select(AliasEvent)
        .where(AliasEvent.library_id == lib.id)
        .order_by(*registry.ALIAS_EVENTS_NEWEST_FIRST.order())
        .limit(limit)
    )
    return list(session.scalars(q))


def all_refs(session: Session, lib: Library, limit: int = 50) -> list[str]:
    """The references a task can be tried on: the name, its aliases, its newest versions."""
    read = registry.library_reads(session, [lib])[0]
    refs = [lib.name] + [f"{lib.name}:{a}" for a in read.aliases]
    refs += [f"{lib.name}@{v.version}" for v in registry.newest_versions(session, lib, limit)]
    return refs


# --- one version ------------------------------------------------------------------------------


@dataclass(frozen=True)
class FileRow:
    name: str
    sha256: str
    size: int | None


def version_files(store: ArtifactStore, row: LibraryVersion) -> list[FileRow]:
    """The files of a stored version, with their sizes on disk (None when missing)."""
    root = store.path(row.digest)
    files = dict((row.manifest or {}).get("files", {}))
    out = []
    for name, digest in sorted(files.items()):
        p = Path(root) / str(name)
        out.append(FileRow(str(name), str(digest), p.stat().st_size if p.is_file() else None))
    manifest = Path(root) / "manifest.json"
    size = manifest.stat().st_size if manifest.is_file() else None
    out.insert(0, FileRow("manifest.json", row.digest, size))
    return out


def version_by_digest(session: Session, digest: str) -> tuple[str, int] | None:
    """(library name, version) of the first version registered with ``digest``."""
    row = session.execute(
        select(Library.name, LibraryVersion.version)
        .join(Library, Library.id == LibraryVersion.library_id)
        .where(LibraryVersion.digest == digest)
        .order_by(LibraryVersion.id)
        .limit(1)
    ).first()
    return (row[0], row[1]) if row is not None else None


def training_job(session: Session, row: LibraryVersion) -> Job | None:
    """The pretraining job behind a version: its own job, or (for a version fitted from a
    parent) the nearest ancestor's pretrain job."""
    seen: set[str] = set()
    current: LibraryVersion | None = row
    for _ in range(MAX_PARENTS):
        if current is None or current.digest in seen:
            return None
        seen.add(current.digest)
        job_id = (current.lineage or {}).get("job_id")
        job = session.get(Job, str(job_id)) if job_id else None
        if job is not None and job.kind == "pretrain":
            return job
        parent = _parent_digest(current)
        current = (
            session.scalars(
                select(LibraryVersion).where(LibraryVersion.digest == parent).limit(1)
            ).first()
            if parent
            else None
        )
    return None


# --- selections and jobs ----------------------------------------------------------------------


def selection_page(
    session: Session, cursor: str | None, limit: int, version_id: int | None = None
) -> tuple[list[Selection], str | None]:
    """Selections, newest first (of one version when ``version_id`` is given), each with
    its version and library loaded in the same query."""
    q = select(Selection).options(joinedload(Selection.version).joinedload(LibraryVersion.library))
    if version_id is not None:
        q = q.where(Selection.version_id == version_id)
    return paginate(session, q, SELECTIONS_NEWEST_FIRST, cursor, limit)


def metric_points(session: Session, job_id: str) -> list[dict[str, Any]]:
    """A job's metric events' data, oldest first (evenly thinned above MAX_CURVE_POINTS)."""
    q = (
        select(JobEvent.data)
        .where(JobEvent.job_id == job_id, JobEvent.type == "metric")
        .order_by(JobEvent.id)
    )
    points = [d for d in session.scalars(q) if isinstance(d, dict)]
    if len(points) > MAX_CURVE_POINTS:
        stride = len(points) / MAX_CURVE_POINTS
        points = [points[int(i * stride)] for i in range(MAX_CURVE_POINTS)] + [points[-1]]
    return points


def event_stats(session: Session, job_id: str) -> tuple[int, int]:
    """(last event id or 0, number of metric events) of a job."""
    last = session.scalar(select(func.max(JobEvent.id)).where(JobEvent.job_id == job_id))
    metrics = session.scalar(
        select(func.count()).where(JobEvent.job_id == job_id, JobEvent.type == "metric")
    )
    return int(last or 0), int(metrics or 0)


def log_events(session: Session, job_id: str, limit: int = 500) -> list[JobEvent]:
    """A job's log lines, oldest first (the last ``limit``)."""
    q = (
        select(JobEvent)
        .where(JobEvent.job_id == job_id, JobEvent.type == "log")
        .order_by(JobEvent.id.desc())
        .limit(limit)
    )
    return list(reversed(list(session.scalars(q))))


def job_counts(session: Session) -> dict[str, int]:
    """How many jobs have each status."""
    return {
        s: int(n) for s, n in session.execute(select(Job.status, func.count()).group_by(Job.status))
    }


def recent_activity(session: Session) -> dict[str, Any]:
    """The home page's counts."""
    return {
        "libraries": int(session.scalar(select(func.count()).select_from(Library)) or 0),
        "versions": int(session.scalar(select(func.count()).select_from(LibraryVersion)) or 0),
        "selections": int(session.scalar(select(func.count()).select_from(Selection)) or 0),
        "jobs": job_counts(session),
        "now": dt.datetime.now(dt.UTC),
    }
