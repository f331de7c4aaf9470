"""Run one claimed job: the body in this thread, a heartbeat thread beside it.

The body reports through its ``JobContext`` (progress, log lines, metric points) and asks
``should_stop()`` at its progress points. Nothing the body reports is written directly: the
heartbeat thread flushes it every ``heartbeat_interval`` seconds in one fenced transaction that
also renews the lease and reads back the cancel flag. A cancel request, a lost lease or a
worker shutdown sets the stop reason; the body stops at its next progress point and the runner
ends the job accordingly (canceled / nothing / re-queued).

Outcomes of the body:
- returns a result dict: succeeded (fenced);
- ``JobFailed`` / a ``ServiceError`` / a ``SpecError``: failed for good (a retry would fail
  the same way);
- any other exception: re-queued while attempts remain, else failed (``internal_error``).
"""

from __future__ import annotations

import importlib
import logging
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from service.errors import ServiceError
from service.jobs import queue
from service.jobs.events import Event, log_event, metric_event
from service.jobs.models import CANCELED, FAILED, SUCCEEDED
from service.jobs.queue import CancelRequested, Claimed, LeaseLost
from service.jobs.schemas import JOB_KINDS, JobError, JobKindSpec
from service.state import ServiceState
from trainer.library.format import LibraryError
from trainer.spec import SpecError

log = logging.getLogger(__name__)

CANCEL = "cancel"
SHUTDOWN = "shutdown"
LEASE_LOST = "lease_lost"
JOBS_DIR = "jobs"


def heartbeat_interval(lease_seconds: float) -> float:
    """Six heartbeats per lease: a lease survives a few missed beats (GC, a busy CPU)."""
    return max(0.1, lease_seconds / 6.0)


class JobFailed(Exception):
    """A permanent failure of the job itself (bad input found late, unsupported request)."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


class JobStopped(Exception):
    """The body stopped because the context asked it to (see ``JobContext.stop_reason``)."""


@dataclass
class JobContext:
    claimed: Claimed
    state: ServiceState
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _events: list[Event] = field(default_factory=list)
    _progress: tuple[int, int | None] | None = None
    _stop_reason: str | None = None

    @property
    def job_id(self) -> str:
        return self.claimed.id

    @property
    def attempt(self) -> int:
        return self.claimed.attempt

    @property
    def params(self) -> dict[str, Any]:
        return self.claimed.params

    @property
    def workdir(self) -> Path:
        """Scratch space of this job in the (shared) artifact store; survives attempts."""
        return self.state.store.root / JOBS_DIR / self.job_id

    # reporting (buffered; written by the heartbeat) --------------------------------------

    def progress(self, step: int, total: int | None) -> None:
        with self._lock:
            self._progress = (int(step), None if total is None else int(total))

    def log(self, message: str, level: str = "info", **data: Any) -> None:
        log.log(logging.getLevelName(level.upper()), "job %s: %s", self.job_id, message)
        with self._lock:
            self._events.append(log_event(message, level, **data))

    def metric(self, step: int, values: dict[str, Any]) -> None:
        with self._lock:
            self._events.append(metric_event(step, values))

    def drain(self) -> tuple[tuple[int, int | None] | None, list[Event]]:
        with self._lock:
            events, self._events = self._events, []
            return self._progress, events

    def put_back(self, events: list[Event]) -> None:
        with self._lock:
            self._events[:0] = events

    # stopping -------------------------------------------------------------------------------

    def stop(self, reason: str) -> None:
        with self._lock:
            if self._stop_reason is None or reason == LEASE_LOST:
                self._stop_reason = reason

    @property
    def stop_reason(self) -> str | None:
        return self._stop_reason

    def should_stop(self) -> bool:
        return self._stop_reason is not None

    def check_stop(self) -> None:
        if self._stop_reason is not None:
            raise JobStopped(self._stop_reason)

    def fence(self, session: Session) -> None:
        """Start ``session``'s transaction with a fenced write; see ``queue.fence``."""
        try:
            queue.fence(session, self.claimed)
        except LeaseLost:
            self.stop(LEASE_LOST)
            raise JobStopped(LEASE_LOST) from None
        except CancelRequested:
            self.stop(CANCEL)
            raise JobStopped(CANCEL) from None


class _Heartbeat(threading.Thread):
    def __init__(self, ctx: JobContext, interval: float) -> None:
        super().__init__(name=f"heartbeat-{ctx.job_id[:8]}", daemon=True)
        self.ctx = ctx
        self.interval = interval
        self._done = threading.Event()

    def run(self) -> None:
        while not self._done.wait(self.interval):
            if not self.beat():
                return

    def beat(self) -> bool:
        ctx = self.ctx
        progress, events = ctx.drain()
        try:
            cancel = queue.heartbeat(ctx.state.sessions, ctx.claimed, progress, events)
        except LeaseLost:
            log.warning("job %s: lease lost; stopping the attempt", ctx.job_id)
            ctx.stop(LEASE_LOST)
            return False
        except SQLAlchemyError as e:  # transient: keep the events for the next beat
            log.warning("job %s: heartbeat failed (%s); retrying", ctx.job_id, e)
            ctx.put_back(events)
            return True
        if cancel and ctx.stop_reason is None:
            log.info("job %s: cancel requested", ctx.job_id)
            ctx.stop(CANCEL)
        return True

    def finish(self) -> None:
        self._done.set()
        self.join(timeout=30)


JobBody = Callable[[JobContext], dict[str, Any]]


def load_body(kind: JobKindSpec) -> JobBody:
    """The worker function of ``kind`` (its ``body``, ``"module:function"``), imported."""
    module, _, name = kind.body.partition(":")
    body: JobBody = getattr(importlib.import_module(module), name)
    return body


def job_bodies() -> dict[str, JobBody]:
    """The body of every job kind (``JOB_KINDS``), imported."""
    return {name: load_body(kind) for name, kind in JOB_KINDS.items()}


def _pathless(e: Exception) -> str:
    """An unexpected error as a job shows it: no file names (an OSError's, a library's)."""
    if isinstance(e, LibraryError):
        return f"{type(e).__name__}: {e.reason}"
    if isinstance(e, OSError):
        return f"{type(e).__name__}: {e.strerror or 'I/O error'}"
    return f"{type(e).__name__}: {e}"


def run_job(ctx: JobContext, bodies: Mapping[str, JobBody]) -> str:
    """Run ``ctx``'s job to an outcome with ``bodies[kind]``; returns the status it ended in
    (or 'lost')."""
    c = ctx.claimed
    hb = _Heartbeat(ctx, heartbeat_interval(ctx.state.settings.lease_seconds))
    hb.start()
    result: dict[str, Any] | None = None
    failure: JobError | None = None
    permanent = False
    try:
        body = bodies.get(c.kind)
        if body is None:
            raise JobFailed("unknown_kind", f"no worker body for job kind {c.kind!r}")
        result = body(ctx)  # finished work stands even if a cancel came in at the very end
    except (JobStopped, InterruptedError):
        if ctx.stop_reason is None:
            failure = JobError(code="interrupted", message="the job body was interrupted")
    except JobFailed as e:
        failure, permanent = JobError(code=e.code, message=e.message), True
    except ServiceError as e:
        failure, permanent = JobError(code=e.code, message=e.message), True
    except SpecError as e:
        failure, permanent = JobError(code="spec_error", message=e.message), True
    except Exception as e:
        # The traceback goes to the server's log only: events and errors are read over the
        # API, and neither may show the server's paths.
        log.exception("job %s attempt %d raised", c.id, c.attempt)
        ctx.log(f"attempt {c.attempt} raised {_pathless(e)}", level="error")
        failure = JobError(code="internal_error", message=_pathless(e))
    except BaseException:
        ctx.stop(SHUTDOWN)
        _end(ctx, hb, None, None, False)
        raise
    return _end(ctx, hb, result, failure, permanent)


def _end(
    ctx: JobContext,
    hb: _Heartbeat,
    result: dict[str, Any] | None,
    failure: JobError | None,
    permanent: bool,
) -> str:
    hb.finish()
    c = ctx.claimed
    sessions = ctx.state.sessions
    progress, events = ctx.drain()
    reason = ctx.stop_reason
    try:
        if reason == LEASE_LOST:
            log.warning("job %s attempt %d: lease lost, result dropped", c.id, c.attempt)
            return "lost"
        if result is not None:
            queue.finish(sessions, c, SUCCEEDED, result=result, progress=progress, events=events)
            return SUCCEEDED
        if failure is not None:
            if permanent:
                queue.finish(
                    sessions,
                    c,
                    FAILED,
                    error=failure,
                    progress=progress,
                    events=[*events, log_event(failure.message, "error")],
                )
                return FAILED
            return queue.retry_or_fail(sessions, c, failure, events)
        if reason == CANCEL:
            queue.finish(sessions, c, CANCELED, progress=progress, events=events)
            return CANCELED
        queue.release(sessions, c, events)  # SHUTDOWN
        return "released"
    except LeaseLost:
        log.warning("job %s attempt %d: lease lost before the end was written", c.id, c.attempt)
        return "lost"
