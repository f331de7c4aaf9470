"""Reading jobs: one job (404 when there is none), its read model, the newest-first list."""

from __future__ import annotations

import datetime as dt

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.db.base import to_read
from service.errors import NotFound
from service.jobs.models import Job
from service.jobs.schemas import JobError, JobProgress, JobRead
from service.pagination import Keyset, aware_datetime, paginate
from service.schemas import Page


def _job_cursor_key(value: str) -> tuple[dt.datetime, str]:
    ts_text, last_id = value.split("|", 1)
    return aware_datetime(ts_text), last_id


# Newest first; a cursor holds "<created_at ISO 8601>|<id>" of a page's last job.
JOBS_NEWEST_FIRST = Keyset(
    (Job.created_at, Job.id),
    descending=True,
    kind=str,
    dump=lambda key: f"{key[0].isoformat()}|{key[1]}",
    load=_job_cursor_key,
)


def get_job(session: Session, job_id: str) -> Job:
    job = session.get(Job, job_id, populate_existing=True)
    if job is None:
        raise NotFound(f"job {job_id!r} does not exist", code="job_not_found")
    return job


def job_read(job: Job) -> JobRead:
    progress = None
    if job.progress_step is not None:
        progress = JobProgress(step=job.progress_step, total=job.progress_total)
    return to_read(
        JobRead,
        job,
        progress=progress,
        error=JobError(**job.error) if job.error else None,
        worker=job.worker_id,
        events_url=f"/jobs/{job.id}/events",
    )


def list_jobs(
    session: Session,
    limit: int,
    cursor: str | None,
    kind: str | None = None,
    status: str | None = None,
) -> Page[JobRead]:
    """Jobs, newest first; keyset cursor on (created_at, id)."""
    q = select(Job)
    if kind is not None:
        q = q.where(Job.kind == kind)
    if status is not None:
        q = q.where(Job.status == status)
    rows, nxt = paginate(session, q, JOBS_NEWEST_FIRST, cursor, limit)
    return Page(items=[job_read(j) for j in rows], next_cursor=nxt)
