"""Reaping: a running job whose ``heartbeat_at`` is older than the lease is re-queued while
``attempt < max_attempts``, else failed with ``lease_expired``; if a cancel had been requested
it ends canceled. Any worker runs the reaper before it claims (``service.jobs.worker``).

The reaper clears the lease token of every job it changes, so the worker that lost the lease
can no longer write to it (the fencing of ``service.jobs.queue``).
"""

from __future__ import annotations

import datetime as dt
import logging
from collections.abc import Callable, Sequence
from typing import Any

from sqlalchemy import ColumnElement, Row, select

from service.db.base import utcnow
from service.jobs.events import append, log_event
from service.jobs.models import CANCELED, FAILED, QUEUED, RUNNING, Job
from service.jobs.queue import Sessions, update_jobs

log = logging.getLogger(__name__)


def reap(sessions: Sessions, lease_seconds: float) -> list[tuple[str, str]]:
    """Expire stale leases; returns (job id, new status) for every job it changed."""
    now = utcnow()
    cutoff = now - dt.timedelta(seconds=lease_seconds)
    stale = (Job.status == RUNNING, Job.heartbeat_at < cutoff)
    no_attempts_left = (
        f"the worker stopped heartbeating (lease of {lease_seconds:g} s expired) "
        "and no attempts are left"
    )
    with sessions() as s:
        if s.scalar(select(Job.id).where(*stale).limit(1)) is None:
            return []
        s.rollback()

        def expire(
            only_if: Sequence[ColumnElement[bool]],
            status: str,
            message: Callable[[Row[Any]], str],
            level: str,
            **values: Any,
        ) -> list[tuple[str, str]]:
            """Give the stale jobs that match ``only_if`` the status ``status`` and each a
            log line; the UPDATEs run in turn, each on the stale rows the last one left."""
            rows = update_jobs(
                s,
                (*stale, *only_if),
                dict(status=status, lease_token=None, updated_at=now, **values),
                Job.id,
                Job.attempt,
                Job.worker_id,
            ).all()
            for r in rows:
                append(s, r.id, r.attempt, [log_event(message(r), level=level)], now)
            return [(r.id, status) for r in rows]

        out = expire(
            (Job.cancel_requested.is_(True),),
            CANCELED,
            lambda r: "the worker stopped heartbeating after a cancel request; canceled",
            "warning",
            finished_at=now,
        )
        out += expire(
            (Job.attempt < Job.max_attempts,),
            QUEUED,
            lambda r: (
                f"attempt {r.attempt} lost its lease (no heartbeat from {r.worker_id} for "
                f"{lease_seconds:g} s); re-queued"
            ),
            "warning",
        )
        out += expire(
            (),
            FAILED,
            lambda r: no_attempts_left,
            "error",
            finished_at=now,
            error={"code": "lease_expired", "message": no_attempts_left},
        )
        s.commit()
    for job_id, status in out:
        log.warning("reaped job %s: %s", job_id, status)
    return out
