"""The trainer worker: reap stale leases, claim the oldest queued job, run it; repeat.

One worker runs one job at a time. ``skillmatch worker`` is a separate process (run as many as
you like against one PostgreSQL; they coordinate only through the jobs table); ``skillmatch
serve`` starts one in a thread of the API process for the embedded default (``--no-worker``
or ``SKILLMATCH_WORKER=false`` turns it off). SIGTERM / SIGINT / server shutdown: the current
job stops at its next progress point and is handed back (queued, attempt not counted).
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
import uuid
from collections.abc import Callable
from types import FrameType

import torch
from sqlalchemy.exc import SQLAlchemyError

from service.jobs import queue, reaper
from service.jobs.runner import SHUTDOWN, JobBody, JobContext, job_bodies, run_job
from service.state import ServiceState

log = logging.getLogger(__name__)

DEFAULT_POLL_S = 1.0


def default_worker_id(tag: str = "worker") -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{tag}:{uuid.uuid4().hex[:6]}"


class Worker:
    def __init__(
        self,
        state: ServiceState,
        worker_id: str | None = None,
        poll_interval: float = DEFAULT_POLL_S,
        bodies: dict[str, JobBody] | None = None,
    ) -> None:
        self.state = state
        self.worker_id = worker_id or default_worker_id()
        self.poll_interval = poll_interval
        self.bodies = bodies or job_bodies()
        self.jobs_run = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._current: JobContext | None = None

    def stop(self) -> None:
        """Stop claiming; the running job (if any) stops and is handed back."""
        self._stop.set()
        with self._lock:
            if self._current is not None:
                self._current.stop(SHUTDOWN)

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def run_once(self) -> str | None:
        """Reap, then claim and run one job; returns its outcome, or None when idle."""
        sessions = self.state.sessions
        reaper.reap(sessions, self.state.settings.lease_seconds)
        if self._stop.is_set():
            return None
        claimed = queue.claim(sessions, self.worker_id)
        if claimed is None:
            return None
        ctx = JobContext(claimed, self.state)
        with self._lock:
            self._current = ctx
            if self._stop.is_set():
                ctx.stop(SHUTDOWN)
        log.info(
            "worker %s: running %s job %s (attempt %d/%d)",
            self.worker_id,
            claimed.kind,
            claimed.id,
            claimed.attempt,
            claimed.max_attempts,
        )
        t0 = time.perf_counter()
        try:
            outcome = run_job(ctx, self.bodies)
        finally:
            with self._lock:
                self._current = None
        self.jobs_run += 1
        log.info(
            "worker %s: job %s %s in %.1f s",
            self.worker_id,
            claimed.id,
            outcome,
            time.perf_counter() - t0,
        )
        return outcome

    def run_forever(self) -> None:
        log.info(
            "worker %s started (lease %g s)", self.worker_id, self.state.settings.lease_seconds
        )
        while not self._stop.is_set():
            try:
                outcome = self.run_once()
            except SQLAlchemyError as e:
                log.warning("worker %s: database error (%s); retrying", self.worker_id, e)
                outcome = None
            if outcome is None:
                self._stop.wait(self.poll_interval)
        log.info("worker %s stopped after %d jobs", self.worker_id, self.jobs_run)


def start_in_process_worker(state: ServiceState) -> Callable[[], None]:
    """The embedded worker of ``skillmatch serve``: a thread; returns its stop function."""
    worker = Worker(state, default_worker_id("serve"))
    thread = threading.Thread(target=worker.run_forever, name="skillmatch-worker", daemon=True)
    thread.start()

    def stop() -> None:
        worker.stop()
        thread.join(timeout=60)
        if thread.is_alive():
            log.warning("the in-process worker did not stop within 60 s")

    return stop


def run_worker_process(poll_interval: float = DEFAULT_POLL_S, worker_id: str | None = None) -> int:
    """``skillmatch worker``: same SKILLMATCH_* settings as the server."""
    from service.config import Settings
    from service.db import migrate

    settings = Settings()
    torch.set_num_threads(settings.torch_threads)
    state = ServiceState.create(settings)
    try:
        migrate.require_current(state.engine)
    except migrate.DatabaseNotMigrated as e:
        log.error("%s", e)
        state.close()
        return 2
    worker = Worker(state, worker_id or default_worker_id(), poll_interval)

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("worker %s: signal %d, stopping", worker.worker_id, signum)
        worker.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        worker.run_forever()
    finally:
        state.close()
    return 0
