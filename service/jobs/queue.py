"""Every state change of a job, each in one transaction.

States: queued -> running -> succeeded | failed | canceled (running -> queued again when a
lease expires with attempts left, or when a worker shuts down and hands its job back).

Claiming (one transaction): PostgreSQL ``SELECT ... FOR UPDATE SKIP LOCKED`` of the oldest
queued row, then ``UPDATE`` it to running with a fresh lease token; concurrent workers skip
each other's locked rows. SQLite: a single ``UPDATE jobs ... WHERE id = (SELECT oldest queued)
RETURNING ...``; SQLite has one writer at a time, so the statement is atomic.

Fencing: every worker write (heartbeat, progress, events, finish, release, the library
registration of a pretrain job) is ``UPDATE ... WHERE id = ? AND lease_token = ? AND status =
'running'`` first, in the same transaction; no row means the lease was lost (reaped, canceled,
taken over) and the write is dropped (``LeaseLost``). The reaper clears the token when it
re-queues a job, so a worker that was merely slow can never write over its successor.

Reaping: a running job whose ``heartbeat_at`` is older than the lease is re-queued while
``attempt < max_attempts``, else failed with ``lease_expired``; if a cancel had been requested
it ends canceled. Any worker runs the reaper before it claims.

Times are the workers' and servers' clocks (UTC); their skew must stay well below the lease.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import logging
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import ColumnElement, Result, Row, insert, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from service.db.base import utcnow
from service.errors import Conflict, Invalid, NotFound
from service.jobs.models import (
    CANCELED,
    FAILED,
    QUEUED,
    RUNNING,
    SUCCEEDED,
    TERMINAL,
    Job,
    JobEvent,
)
from service.jobs.schemas import JobError, JobEventPage, JobEventRead, JobProgress, JobRead
from service.jsonsafe import json_safe
from service.pagination import Keyset, aware_datetime, page_after, paginate
from service.schemas import Page

log = logging.getLogger(__name__)

Sessions = sessionmaker[Session]
# (type, message, data): one event to append.
Event = tuple[str, str | None, dict[str, Any] | None]


class LeaseLost(Exception):
    """This worker's lease on the job is gone (reaped, finished, taken over): stop writing."""


class CancelRequested(Exception):
    """A fenced write found a cancel request: the body must stop and end canceled."""


@dataclass(frozen=True)
class Claimed:
    id: str
    kind: str
    params: dict[str, Any]
    attempt: int
    max_attempts: int
    lease_token: str
    worker_id: str


def log_event(message: str, level: str = "info", **data: Any) -> Event:
    return ("log", message, json_safe({"level": level, **data}))


def metric_event(step: int, values: dict[str, Any]) -> Event:
    return ("metric", None, json_safe({"step": step, **values}))


def _event_rows(
    job_id: str, attempt: int, events: Sequence[Event], now: dt.datetime
) -> list[dict[str, Any]]:
    return [
        {
            "job_id": job_id,
            "attempt": attempt,
            "type": t,
            "message": m,
            "data": d,
            "created_at": now,
        }
        for t, m, d in events
    ]


def _append(
    session: Session, job_id: str, attempt: int, events: Sequence[Event], now: dt.datetime
) -> None:
    if events:
        session.execute(insert(JobEvent), _event_rows(job_id, attempt, events, now))


def _update(
    session: Session,
    where: Sequence[ColumnElement[bool]],
    values: Mapping[str, Any],
    *returning: Any,
) -> Result[Any]:
    """``UPDATE jobs SET values WHERE where RETURNING returning`` (rows the ORM session holds
    are not synchronised: every caller reads the returned columns, or re-reads the job)."""
    return session.execute(
        update(Job)
        .where(*where)
        .values(**values)
        .returning(*returning)
        .execution_options(synchronize_session=False)
    )


# --- submit and read (API side) ------------------------------------------------------------


def request_hash(body: Any) -> str:
    return hashlib.sha256(
        json.dumps(body, sort_keys=True, separators=(",", ":")).encode()
    ).hexdigest()


def find_by_key(session: Session, scope: str, key: str) -> Job | None:
    return session.scalar(
        select(Job).where(Job.idempotency_scope == scope, Job.idempotency_key == key)
    )


def same_request(job: Job, digest: str) -> Job:
    if job.request_hash != digest:
        raise Invalid(
            "this Idempotency-Key was already used with a different request body",
            code="idempotency_key_reused",
            detail={"job_id": job.id},
        )
    return job


def submit(
    session: Session,
    *,
    kind: str,
    params: dict[str, Any],
    max_attempts: int,
    body_hash: str,
    scope: str | None = None,
    key: str | None = None,
) -> tuple[Job, bool]:
    """Insert a queued job; with an idempotency key, the same (scope, key) and the same body
    give back the first job (created False), a different body is a 422."""

    if key is not None:
        found = find_by_key(session, scope or "", key)
        if found is not None:
            return same_request(found, body_hash), False
    now = utcnow()
    job = Job(
        id=uuid.uuid4().hex,
        kind=kind,
        status=QUEUED,
        params=json_safe(params),
        attempt=0,
        max_attempts=max_attempts,
        cancel_requested=False,
        idempotency_scope=(scope or "") if key is not None else None,
        idempotency_key=key,
        request_hash=body_hash,
        created_at=now,
        updated_at=now,
    )
    session.add(job)
    try:
        session.flush()
        _append(session, job.id, 0, [log_event(f"{kind} job queued")], now)
        session.commit()
    except IntegrityError:
        session.rollback()  # a concurrent request with the same key won
        found = find_by_key(session, scope or "", key) if key is not None else None
        if found is None:
            raise
        return same_request(found, body_hash), False
    return job, True


def get_job(session: Session, job_id: str) -> Job:
    job = session.get(Job, job_id, populate_existing=True)
    if job is None:
        raise NotFound(f"job {job_id!r} does not exist", code="job_not_found")
    return job


def job_read(job: Job) -> JobRead:
    progress = None
    if job.progress_step is not None:
        progress = JobProgress(step=job.progress_step, total=job.progress_total)
    error = JobError(**job.error) if job.error else None
    return JobRead(
        id=job.id,
        kind=job.kind,
        status=job.status,  # type: ignore[arg-type]
        params=job.params,
        attempt=job.attempt,
        max_attempts=job.max_attempts,
        progress=progress,
        result=job.result,
        error=error,
        cancel_requested=job.cancel_requested,
        worker=job.worker_id,
        created_at=job.created_at,
        started_at=job.started_at,
        heartbeat_at=job.heartbeat_at,
        finished_at=job.finished_at,
        events_url=f"/jobs/{job.id}/events",
    )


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
# Oldest first; the event API pages by the last event id seen (?after=), not a cursor.
EVENTS_IN_ORDER = Keyset((JobEvent.id,), kind=int)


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


def list_events(
    session: Session,
    job_id: str,
    after: int | None,
    limit: int,
    type_: str | None = None,
    attempt: int | None = None,
) -> JobEventPage:
    get_job(session, job_id)
    q = select(JobEvent).where(JobEvent.job_id == job_id)
    if type_ is not None:
        q = q.where(JobEvent.type == type_)
    if attempt is not None:
        q = q.where(JobEvent.attempt == attempt)
    rows, more = page_after(session, q, EVENTS_IN_ORDER, None if after is None else (after,), limit)
    items = [
        JobEventRead(
            id=e.id,
            attempt=e.attempt,
            type=e.type,  # type: ignore[arg-type]
            message=e.message,
            data=e.data,
            created_at=e.created_at,
        )
        for e in rows
    ]
    return JobEventPage(items=items, next_after=rows[-1].id if rows else after, has_more=more)


def request_cancel(session: Session, job_id: str) -> Job:
    """Queued: canceled now. Running: flagged; the worker sees it at its next heartbeat and
    ends the job canceled. Already canceled: unchanged. Succeeded or failed: 409."""
    now = utcnow()
    done = _update(
        session,
        (Job.id == job_id, Job.status == QUEUED),
        dict(
            status=CANCELED,
            cancel_requested=True,
            finished_at=now,
            updated_at=now,
            lease_token=None,
        ),
        Job.attempt,
    ).one_or_none()
    if done is not None:
        _append(session, job_id, done.attempt, [log_event("canceled before it ran")], now)
        session.commit()
        return get_job(session, job_id)
    flagged = _update(
        session,
        (Job.id == job_id, Job.status == RUNNING, Job.cancel_requested.is_(False)),
        dict(cancel_requested=True, updated_at=now),
        Job.attempt,
    ).one_or_none()
    if flagged is not None:
        _append(
            session,
            job_id,
            flagged.attempt,
            [log_event("cancel requested; the worker stops at its next heartbeat")],
            now,
        )
    session.commit()
    job = get_job(session, job_id)
    if job.status in (SUCCEEDED, FAILED):
        raise Conflict(
            f"job {job_id} already {job.status}; it cannot be canceled",
            code="job_finished",
            detail={"status": job.status},
        )
    return job


# --- worker side ---------------------------------------------------------------------------


def has_queued(sessions: Sessions) -> bool:
    with sessions() as s:
        return s.scalar(select(Job.id).where(Job.status == QUEUED).limit(1)) is not None


def claim(sessions: Sessions, worker_id: str) -> Claimed | None:
    """Take the oldest queued job (FIFO by creation) and lease it to ``worker_id``."""
    if not has_queued(sessions):  # read-only when idle: no write lock per poll
        return None
    token = uuid.uuid4().hex
    now = utcnow()
    values = dict(
        status=RUNNING,
        attempt=Job.attempt + 1,
        lease_token=token,
        worker_id=worker_id[:128],
        heartbeat_at=now,
        started_at=now,
        updated_at=now,
        cancel_requested=False,
        progress_step=None,
        progress_total=None,
    )
    cols = (Job.id, Job.kind, Job.params, Job.attempt, Job.max_attempts)
    oldest = select(Job.id).where(Job.status == QUEUED).order_by(Job.created_at, Job.id).limit(1)
    with sessions() as s:
        if s.get_bind().dialect.name == "postgresql":
            job_id = s.scalar(oldest.with_for_update(skip_locked=True))
            if job_id is None:
                s.rollback()
                return None
            where: ColumnElement[bool] = Job.id == job_id
        else:
            where = Job.id == oldest.scalar_subquery()
        row = _update(s, (where, Job.status == QUEUED), values, *cols).one_or_none()
        if row is None:
            s.rollback()
            return None
        _append(
            s,
            row.id,
            row.attempt,
            [
                log_event(
                    f"attempt {row.attempt}/{row.max_attempts} started on {worker_id}",
                    worker=worker_id,
                )
            ],
            now,
        )
        s.commit()
    return Claimed(
        row.id, row.kind, dict(row.params), row.attempt, row.max_attempts, token, worker_id
    )


def _try_fenced_update(
    session: Session,
    c: Claimed,
    values: Mapping[str, Any],
    *returning: Any,
    only_if: Sequence[ColumnElement[bool]] = (),
) -> Row[Any] | None:
    """The fenced write: update the job row only while ``c`` holds its lease (same id and
    lease token, still running) and ``only_if`` holds; the ``returning`` columns (default: the
    id) of the updated row, or None when it did not match."""
    fenced = (Job.id == c.id, Job.lease_token == c.lease_token, Job.status == RUNNING, *only_if)
    return _update(session, fenced, values, *(returning or (Job.id,))).one_or_none()


def _fenced_update(
    session: Session, c: Claimed, values: Mapping[str, Any], *returning: Any
) -> Row[Any]:
    """``_try_fenced_update``; no row means the lease is lost: roll back, raise LeaseLost."""
    row = _try_fenced_update(session, c, values, *returning)
    if row is None:
        session.rollback()
        raise LeaseLost(c.id)
    return row


def fence(session: Session, c: Claimed) -> None:
    """Open the session's transaction with a fenced write (heartbeat) on the job row: the rest
    of the transaction commits only while this worker holds the lease (the row stays locked:
    PostgreSQL row lock, SQLite write lock). Raises LeaseLost or CancelRequested."""
    now = utcnow()
    row = _fenced_update(session, c, {"heartbeat_at": now, "updated_at": now}, Job.cancel_requested)
    if row.cancel_requested:
        session.rollback()
        raise CancelRequested(c.id)


def heartbeat(
    sessions: Sessions,
    c: Claimed,
    progress: tuple[int, int | None] | None = None,
    events: Sequence[Event] = (),
) -> bool:
    """Renew the lease, store progress and events; returns whether cancel was requested."""
    now = utcnow()
    values: dict[str, Any] = {"heartbeat_at": now, "updated_at": now}
    if progress is not None:
        values.update(progress_step=progress[0], progress_total=progress[1])
    with sessions() as s:
        row = _fenced_update(s, c, values, Job.cancel_requested)
        _append(s, c.id, c.attempt, events, now)
        s.commit()
        return bool(row.cancel_requested)


def finish(
    sessions: Sessions,
    c: Claimed,
    status: str,
    *,
    result: dict[str, Any] | None = None,
    error: JobError | None = None,
    progress: tuple[int, int | None] | None = None,
    events: Sequence[Event] = (),
) -> None:
    """End the job (succeeded | failed | canceled), fenced."""
    if status not in TERMINAL:
        raise ValueError(status)
    now = utcnow()
    values: dict[str, Any] = {
        "status": status,
        "finished_at": now,
        "updated_at": now,
        "heartbeat_at": now,
        "lease_token": None,
        "result": json_safe(result) if result is not None else None,
        "error": error.model_dump() if error is not None else None,
    }
    if progress is not None:
        values.update(progress_step=progress[0], progress_total=progress[1])
    with sessions() as s:
        _fenced_update(s, c, values)
        _append(s, c.id, c.attempt, [*events, log_event(f"attempt {c.attempt} {status}")], now)
        s.commit()


def release(sessions: Sessions, c: Claimed, events: Sequence[Event] = ()) -> None:
    """Hand the job back (worker shutting down): queued again, this attempt not counted."""
    now = utcnow()
    with sessions() as s:
        _fenced_update(
            s, c, dict(status=QUEUED, lease_token=None, attempt=Job.attempt - 1, updated_at=now)
        )
        _append(
            s,
            c.id,
            c.attempt,
            [*events, log_event(f"worker {c.worker_id} shut down; job re-queued")],
            now,
        )
        s.commit()


def retry_or_fail(
    sessions: Sessions, c: Claimed, error: JobError, events: Sequence[Event] = ()
) -> str:
    """After an unexpected error: re-queue while attempts remain, else fail. Fenced."""
    now = utcnow()
    with sessions() as s:
        row = _try_fenced_update(
            s,
            c,
            dict(status=QUEUED, lease_token=None, updated_at=now),
            only_if=(Job.attempt < Job.max_attempts,),
        )
        if row is not None:
            _append(
                s,
                c.id,
                c.attempt,
                [
                    *events,
                    log_event(
                        f"attempt {c.attempt} failed ({error.code}: {error.message}); re-queued",
                        level="error",
                    ),
                ],
                now,
            )
            s.commit()
            return QUEUED
    finish(sessions, c, FAILED, error=error, events=events)
    return FAILED


def reap(sessions: Sessions, lease_seconds: float) -> list[tuple[str, str]]:
    """Expire stale leases; returns (job id, new status) for every job it changed."""
    now = utcnow()
    cutoff = now - dt.timedelta(seconds=lease_seconds)
    stale = (Job.status == RUNNING, Job.heartbeat_at < cutoff)
    with sessions() as s:
        if s.scalar(select(Job.id).where(*stale).limit(1)) is None:
            return []
        s.rollback()
        out: list[tuple[str, str]] = []
        canceled = _update(
            s,
            (*stale, Job.cancel_requested.is_(True)),
            dict(status=CANCELED, lease_token=None, finished_at=now, updated_at=now),
            Job.id,
            Job.attempt,
        ).all()
        for r in canceled:
            _append(
                s,
                r.id,
                r.attempt,
                [
                    log_event(
                        "the worker stopped heartbeating after a cancel request; canceled",
                        level="warning",
                    )
                ],
                now,
            )
            out.append((r.id, CANCELED))
        requeued = _update(
            s,
            (*stale, Job.attempt < Job.max_attempts),
            dict(status=QUEUED, lease_token=None, updated_at=now),
            Job.id,
            Job.attempt,
            Job.worker_id,
        ).all()
        for q in requeued:
            _append(
                s,
                q.id,
                q.attempt,
                [
                    log_event(
                        f"attempt {q.attempt} lost its lease (no heartbeat from {q.worker_id} for "
                        f"{lease_seconds:g} s); re-queued",
                        level="warning",
                    )
                ],
                now,
            )
            out.append((q.id, QUEUED))
        message = (
            f"the worker stopped heartbeating (lease of {lease_seconds:g} s expired) "
            "and no attempts are left"
        )
        failed = _update(
            s,
            stale,
            dict(
                status=FAILED,
                lease_token=None,
                finished_at=now,
                updated_at=now,
                error={"code": "lease_expired", "message": message},
            ),
            Job.id,
            Job.attempt,
        ).all()
        for f in failed:
            _append(s, f.id, f.attempt, [log_event(message, level="error")], now)
            out.append((f.id, FAILED))
        s.commit()
    for job_id, status in out:
        log.warning("reaped job %s: %s", job_id, status)
    return out
