"""A job's events: log lines and metric points, appended in the transaction of the state
change (or the worker's fenced write) they belong to, and read by the API oldest first."""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from typing import Any

from sqlalchemy import insert, select
from sqlalchemy.orm import Session

from service.db.base import to_read
from service.jobs.models import JobEvent
from service.jobs.reads import get_job
from service.jobs.schemas import JobEventPage, JobEventRead
from service.jsonsafe import json_safe
from service.pagination import Keyset, page_after

# (type, message, data): one event to append.
Event = tuple[str, str | None, dict[str, Any] | None]

# Oldest first; the event API pages by the last event id seen (?after=), not a cursor.
EVENTS_IN_ORDER = Keyset((JobEvent.id,), kind=int)


def log_event(message: str, level: str = "info", **data: Any) -> Event:
    return ("log", message, json_safe({"level": level, **data}))


def metric_event(step: int, values: dict[str, Any]) -> Event:
    return ("metric", None, json_safe({"step": step, **values}))


def append(
    session: Session, job_id: str, attempt: int, events: Sequence[Event], now: dt.datetime
) -> None:
    """Add ``events`` of attempt ``attempt`` to the session's transaction."""
    if events:
        session.execute(
            insert(JobEvent),
            [
                dict(job_id=job_id, attempt=attempt, type=t, message=m, data=d, created_at=now)
                for t, m, d in events
            ],
        )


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
    return JobEventPage(
        items=[to_read(JobEventRead, e) for e in rows],
        next_after=rows[-1].id if rows else after,
        has_more=more,
    )
