"""``/jobs``: submit pretrain / finetune / evaluate / fit_dynamics jobs, follow and cancel them."""

from __future__ import annotations

import time
import uuid
from collections.abc import AsyncIterator, Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TextIO

import httpx

from skillmatch_client._base import IDEMPOTENCY_HEADER, NOT_GIVEN, path
from skillmatch_client._exceptions import WaitTimeoutError
from skillmatch_client._pagination import AsyncPaginator, SyncPage
from skillmatch_client.resources._resource import (
    AsyncResource,
    Listing,
    ResponseReader,
    SyncResource,
    T,
)
from skillmatch_client.types import Job, JobEvent

if TYPE_CHECKING:
    from skillmatch_client._progress import JobProgressBar

__all__ = ["Jobs", "AsyncJobs", "new_idempotency_key"]

#: ``progress=`` of :meth:`Jobs.wait`: a bar on stderr (True), none (False), or your callback.
Progress = bool | Callable[[Job], Any]


def new_idempotency_key() -> str:
    return f"skm-{uuid.uuid4().hex}"


def _create(
    kind: str,
    params: Mapping[str, Any] | None,
    max_attempts: int | None,
    idempotency_key: str | None,
    extra_body: Mapping[str, Any] | None,
) -> tuple[dict[str, Any], dict[str, str]]:
    """The body and headers of ``POST /jobs``: an ``Idempotency-Key``, a fresh one unless the
    caller gave one."""
    body: dict[str, Any] = {"kind": kind, "params": dict(params or {})}
    if max_attempts is not None:
        body["max_attempts"] = max_attempts
    if extra_body:
        body.update(extra_body)
    return body, {IDEMPOTENCY_HEADER: idempotency_key or new_idempotency_key()}


def _job_id(job: str | Job) -> str:
    return job.id if isinstance(job, Job) else str(job)


@dataclass(frozen=True)
class _Events(Listing[JobEvent]):
    """A job's events: pages ``{items, next_after, has_more}``, asked for with ``?after=``."""

    cursor: str = "after"

    def read(
        self, client: ResponseReader, response: httpx.Response
    ) -> tuple[list[JobEvent], str | None]:
        """The cursor is ``next_after`` while ``has_more``."""
        body, items = client._page_items(response, JobEvent, "an event page")
        nxt = body.get("next_after")
        more = bool(body.get("has_more")) and nxt is not None and bool(items)
        return items, str(nxt) if more else None


def _events(
    job: str | Job,
    after: int | None,
    limit: int | None,
    type: str | None,
    attempt: int | None,
    timeout: T,
) -> _Events:
    q = {"after": after, "limit": limit, "type": type, "attempt": attempt}
    return _Events(path("jobs", _job_id(job), "events"), JobEvent, q, timeout)


class _Watcher:
    """Feeds polled job states to the progress bar or the callback of ``wait``."""

    def __init__(self, job_id: str, progress: Progress, file: TextIO | None) -> None:
        self.bar: JobProgressBar | None = None
        self.callback: Callable[[Job], Any] | None = None
        if callable(progress) and not isinstance(progress, bool):
            self.callback = progress
        elif progress:
            from skillmatch_client._progress import make_bar

            self.bar = make_bar(f"job {job_id[:12]}", file)

    def __call__(self, job: Job) -> None:
        if self.bar is not None:
            self.bar.update(job)
        if self.callback is not None:
            self.callback(job)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class _Deadline:
    """The clock of a polling loop (``follow``, ``wait``): polls every ``poll_interval``
    seconds until ``timeout`` seconds from now, or without end."""

    def __init__(self, job: str | Job, timeout: float | None, poll_interval: float) -> None:
        self.job_id = _job_id(job)
        self.timeout = timeout
        self.interval = poll_interval
        self.at = None if self.timeout is None else time.monotonic() + self.timeout

    def next_sleep(self, job: Job | None = None) -> float:
        """Seconds to sleep before the next poll; past the deadline, raise
        :class:`WaitTimeoutError` (with the last polled ``job``, when given)."""
        if self.at is None:
            return self.interval
        if time.monotonic() >= self.at:
            if job is None:
                raise WaitTimeoutError(f"job {self.job_id} is still running after {self.timeout} s")
            raise WaitTimeoutError(
                f"job {job.id} is still {job.status} after {self.timeout} s", job=job
            )
        return max(0.0, min(self.interval, self.at - time.monotonic()))


class Jobs(SyncResource):
    def create(
        self,
        kind: str,
        params: Mapping[str, Any] | None = None,
        *,
        max_attempts: int | None = None,
        idempotency_key: str | None = None,
        extra_body: Mapping[str, Any] | None = None,
        timeout: T = NOT_GIVEN,
    ) -> Job:
        """Submit a job (``pretrain`` | ``finetune`` | ``evaluate`` | ``fit_dynamics``): 202 and
        the queued job. ``extra_body`` is merged into the JSON body.

        Every submission carries an ``Idempotency-Key`` (a fresh one unless you pass yours),
        the same on every retry, so a retried submission never makes two jobs. Pass the same
        key again yourself to get the original job back.
        """
        body, headers = _create(kind, params, max_attempts, idempotency_key, extra_body)
        return self._call("POST", "/jobs", Job, json=body, headers=headers, timeout=timeout)

    def get(self, job: str | Job, *, timeout: T = NOT_GIVEN) -> Job:
        return self._call("GET", path("jobs", _job_id(job)), Job, timeout=timeout)

    def list(
        self,
        *,
        status: str | None = None,
        kind: str | None = None,
        limit: int | None = None,
        timeout: T = NOT_GIVEN,
    ) -> SyncPage[Job]:
        """Jobs, newest first, optionally filtered; ``limit`` is the page size; iterate the
        page for all of them."""
        q = {"status": status, "kind": kind, "limit": limit}
        return self._page(Listing("/jobs", Job, q, timeout))

    def cancel(self, job: str | Job, *, timeout: T = NOT_GIVEN) -> Job:
        """Ask for cancellation: a queued job is canceled at once, a running one at its next
        heartbeat (``wait()`` for the final state)."""
        return self._call("POST", path("jobs", _job_id(job), "cancel"), Job, timeout=timeout)

    def events(
        self,
        job: str | Job,
        *,
        after: int | None = None,
        limit: int | None = None,
        type: str | None = None,
        attempt: int | None = None,
        timeout: T = NOT_GIVEN,
    ) -> SyncPage[JobEvent]:
        """The job's logs and metrics (``type="log"`` | ``"metric"`` for one kind; ``attempt``
        for one attempt), oldest first, with ids above ``after``; iterating the page runs
        over every event there is now (see :meth:`follow` to keep listening)."""
        return self._page(_events(job, after, limit, type, attempt, timeout))

    def follow(
        self,
        job: str | Job,
        *,
        after: int | None = None,
        poll_interval: float = 1.0,
        timeout: float | None = None,
    ) -> Iterator[JobEvent]:
        """Yield the job's events as they come, until the job is done (then the last ones);
        ``poll_interval`` and ``timeout`` as in :meth:`wait`."""
        deadline = _Deadline(job, timeout, poll_interval)
        while True:
            done = self.get(deadline.job_id).done
            for event in self.events(deadline.job_id, after=after):
                after = event.id
                yield event
            if done:
                return
            self._client._sleep(deadline.next_sleep())

    def wait(
        self,
        job: str | Job,
        *,
        timeout: float | None = None,
        poll_interval: float = 1.0,
        progress: Progress = False,
        file: TextIO | None = None,
    ) -> Job:
        """Poll (every ``poll_interval`` seconds) until the job is succeeded, failed or
        canceled, and return it (check ``job.status``). ``timeout`` (seconds, None: no limit)
        raises :class:`WaitTimeoutError`; the job goes on. ``progress=True`` draws a bar on
        stderr, or ``file`` (tqdm when installed); a callable gets every polled :class:`Job`
        instead."""
        deadline = _Deadline(job, timeout, poll_interval)
        watcher = _Watcher(deadline.job_id, progress, file)
        try:
            while True:
                current = self.get(deadline.job_id)
                watcher(current)
                if current.done:
                    return current
                self._client._sleep(deadline.next_sleep(current))
        finally:
            watcher.close()


class AsyncJobs(AsyncResource):
    async def create(
        self,
        kind: str,
        params: Mapping[str, Any] | None = None,
        *,
        max_attempts: int | None = None,
        idempotency_key: str | None = None,
        extra_body: Mapping[str, Any] | None = None,
        timeout: T = NOT_GIVEN,
    ) -> Job:
        body, headers = _create(kind, params, max_attempts, idempotency_key, extra_body)
        return await self._call("POST", "/jobs", Job, json=body, headers=headers, timeout=timeout)

    async def get(self, job: str | Job, *, timeout: T = NOT_GIVEN) -> Job:
        return await self._call("GET", path("jobs", _job_id(job)), Job, timeout=timeout)

    def list(
        self,
        *,
        status: str | None = None,
        kind: str | None = None,
        limit: int | None = None,
        timeout: T = NOT_GIVEN,
    ) -> AsyncPaginator[Job]:
        q = {"status": status, "kind": kind, "limit": limit}
        return self._page(Listing("/jobs", Job, q, timeout))

    async def cancel(self, job: str | Job, *, timeout: T = NOT_GIVEN) -> Job:
        return await self._call("POST", path("jobs", _job_id(job), "cancel"), Job, timeout=timeout)

    def events(
        self,
        job: str | Job,
        *,
        after: int | None = None,
        limit: int | None = None,
        type: str | None = None,
        attempt: int | None = None,
        timeout: T = NOT_GIVEN,
    ) -> AsyncPaginator[JobEvent]:
        return self._page(_events(job, after, limit, type, attempt, timeout))

    async def follow(
        self,
        job: str | Job,
        *,
        after: int | None = None,
        poll_interval: float = 1.0,
        timeout: float | None = None,
    ) -> AsyncIterator[JobEvent]:
        deadline = _Deadline(job, timeout, poll_interval)
        while True:
            done = (await self.get(deadline.job_id)).done
            async for event in self.events(deadline.job_id, after=after):
                after = event.id
                yield event
            if done:
                return
            await self._client._sleep(deadline.next_sleep())

    async def wait(
        self,
        job: str | Job,
        *,
        timeout: float | None = None,
        poll_interval: float = 1.0,
        progress: Progress = False,
        file: TextIO | None = None,
    ) -> Job:
        deadline = _Deadline(job, timeout, poll_interval)
        watcher = _Watcher(deadline.job_id, progress, file)
        try:
            while True:
                current = await self.get(deadline.job_id)
                watcher(current)
                if current.done:
                    return current
                await self._client._sleep(deadline.next_sleep(current))
        finally:
            watcher.close()
