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

Reaping (re-queueing or ending the jobs whose lease expired): ``service.jobs.reaper``.

Times are the workers' and servers' clocks (UTC); their skew must stay well below the lease.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import ColumnElement, Result, Row, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from service.db.base import utcnow
from service.errors import Conflict, Invalid
from service.jobs.events import Event, append, log_event
from service.jobs.models import CANCELED, FAILED, QUEUED, RUNNING, SUCCEEDED, TERMINAL, Job
from service.jobs.reads import get_job
from service.jobs.schemas import JobError
from service.jsonsafe import json_safe

Sessions = sessionmaker[Session]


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


def update_jobs(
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


def _progress(progress: tuple[int, int | None] | None) -> dict[str, Any]:
    """The columns of a progress report (none when there is no report)."""
    if progress is None:
        return {}
    return {"progress_step": progress[0], "progress_total": progress[1]}


# --- submit and cancel (API side) ----------------------------------------------------------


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
        append(session, job.id, 0, [log_event(f"{kind} job queued")], now)
        session.commit()
    except IntegrityError:
        session.rollback()  # a concurrent request with the same key won
        found = find_by_key(session, scope or "", key) if key is not None else None
        if found is None:
            raise
        return same_request(found, body_hash), False
    return job, True


def request_cancel(session: Session, job_id: str) -> Job:
    """Queued: canceled now. Running: flagged; the worker sees it at its next heartbeat and
    ends the job canceled. Already canceled: unchanged. Succeeded or failed: 409."""
    now = utcnow()
    done = update_jobs(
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
        append(session, job_id, done.attempt, [log_event("canceled before it ran")], now)
        session.commit()
        return get_job(session, job_id)
    flagged = update_jobs(
        session,
        (Job.id == job_id, Job.status == RUNNING, Job.cancel_requested.is_(False)),
        dict(cancel_requested=True, updated_at=now),
        Job.attempt,
    ).one_or_none()
    if flagged is not None:
        message = "cancel requested; the worker stops at its next heartbeat"
        append(session, job_id, flagged.attempt, [log_event(message)], now)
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
        row = update_jobs(s, (where, Job.status == QUEUED), values, *cols).one_or_none()
        if row is None:
            s.rollback()
            return None
        started = f"attempt {row.attempt}/{row.max_attempts} started on {worker_id}"
        append(s, row.id, row.attempt, [log_event(started, worker=worker_id)], now)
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
    return update_jobs(session, fenced, values, *(returning or (Job.id,))).one_or_none()


def _fenced_update(
    session: Session, c: Claimed, values: Mapping[str, Any], *returning: Any
) -> Row[Any]:
    """``_try_fenced_update``; no row means the lease is lost: roll back, raise LeaseLost."""
    row = _try_fenced_update(session, c, values, *returning)
    if row is None:
        session.rollback()
        raise LeaseLost(c.id)
    return row


def _fenced_write(
    sessions: Sessions,
    c: Claimed,
    values: Mapping[str, Any],
    events: Sequence[Event],
    now: dt.datetime,
    *returning: Any,
) -> Row[Any]:
    """One transaction: the fenced update of the job row, then ``events`` of this attempt."""
    with sessions() as s:
        row = _fenced_update(s, c, values, *returning)
        append(s, c.id, c.attempt, events, now)
        s.commit()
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
    values = {"heartbeat_at": now, "updated_at": now, **_progress(progress)}
    row = _fenced_write(sessions, c, values, events, now, Job.cancel_requested)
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
        **_progress(progress),
    }
    _fenced_write(sessions, c, values, [*events, log_event(f"attempt {c.attempt} {status}")], now)


def release(sessions: Sessions, c: Claimed, events: Sequence[Event] = ()) -> None:
    """Hand the job back (worker shutting down): queued again, this attempt not counted."""
    now = utcnow()
    values = dict(status=QUEUED, lease_token=None, attempt=Job.attempt - 1, updated_at=now)
    shut_down = log_event(f"worker {c.worker_id} shut down; job re-queued")
    _fenced_write(sessions, c, values, [*events, shut_down], now)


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
            failed = f"attempt {c.attempt} failed ({error.code}: {error.message}); re-queued"
            append(s, c.id, c.attempt, [*events, log_event(failed, level="error")], now)
            s.commit()
            return QUEUED
    finish(sessions, c, FAILED, error=error, events=events)
    return FAILED
