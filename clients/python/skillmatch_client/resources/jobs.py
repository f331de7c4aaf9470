"""``/jobs``: submit pretrain / finetune / evaluate jobs, follow and cancel them."""

from __future__ import annotations

import time
import uuid
from collections.abc import AsyncIterator, Callable, Iterator, Mapping
from typing import TYPE_CHECKING, Any, TextIO

import httpx

from skillmatch_client._base import (
    IDEMPOTENCY_HEADER,
    NOT_GIVEN,
    BaseClient,
    NotGiven,
    Timeout,
    path,
)
from skillmatch_client._exceptions import WaitTimeoutError
from skillmatch_client._pagination import AsyncPage, AsyncPaginator, SyncPage
from skillmatch_client.resources._resource import AsyncResource, SyncResource
from skillmatch_client.types import Job, JobEvent

if TYPE_CHECKING:
    from skillmatch_client._progress import JobProgressBar

__all__ = ["Jobs", "AsyncJobs", "new_idempotency_key"]

T = Timeout | NotGiven
#: ``progress=`` of :meth:`Jobs.wait`: a bar on stderr (True), none (False), or your callback.
Progress = bool | Callable[[Job], Any]


def new_idempotency_key() -> str:
    return f"skm-{uuid.uuid4().hex}"


def _create_body(
    kind: str,
    params: Mapping[str, Any] | None,
    max_attempts: int | None,
    extra: Mapping[str, Any] | None,
) -> dict[str, Any]:
    body: dict[str, Any] = {"kind": kind, "params": dict(params or {})}
    if max_attempts is not None:
        body["max_attempts"] = max_attempts
    if extra:
        body.update(extra)
    return body


def _job_id(job: str | Job) -> str:
    return job.id if isinstance(job, Job) else str(job)


class _Watcher:
    """Feeds polled job states to the progress bar or the callback."""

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
    """The clock of a polling loop (``follow``, ``wait``): ``timeout`` seconds from now, or
    none."""

    def __init__(self, job_id: str, timeout: float | None) -> None:
        self.job_id = job_id
        self.timeout = timeout
        self.at = None if timeout is None else time.monotonic() + timeout

    def next_sleep(self, interval: float, job: Job | None = None) -> float:
        """Seconds to sleep before the next poll; past the deadline, raise
        :class:`WaitTimeoutError` (with the last polled ``job``, when given)."""
        if self.at is None:
            return interval
        if time.monotonic() >= self.at:
            if job is None:
                raise WaitTimeoutError(f"job {self.job_id} is still running after {self.timeout} s")
            raise WaitTimeoutError(
                f"job {job.id} is still {job.status} after {self.timeout} s", job=job
            )
        return max(0.0, min(interval, self.at - time.monotonic()))


def _event_page(
    client: BaseClient[Any], response: httpx.Response
) -> tuple[list[JobEvent], str | None]:
    """``{items, next_after, has_more}``: the cursor is ``next_after`` while ``has_more``."""
    body, items = client._page_items(response, JobEvent, "an event page")
    nxt = body.get("next_after")
    more = bool(body.get("has_more")) and nxt is not None and bool(items)
    return items, str(nxt) if more else None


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
        """Submit a job (``pretrain`` | ``finetune`` | ``evaluate``): 202 and the queued job.

        Every submission carries an ``Idempotency-Key`` (a fresh one unless you pass yours),
        the same on every retry, so a retried submission never makes two jobs. Pass the same
        key again yourself to get the original job back.
        """
        key = idempotency_key or new_idempotency_key()
        return self._call(
            "POST",
            "/jobs",
            Job,
            json=_create_body(kind, params, max_attempts, extra_body),
            headers={IDEMPOTENCY_HEADER: key},
            timeout=timeout,
        )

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
        """Jobs, newest first, optionally filtered; iterate the page for all of them."""
        return self._page("/jobs", Job, {"status": status, "kind": kind, "limit": limit}, timeout)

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
        p = path("jobs", _job_id(job), "events")
        response = self._client.request(
            "GET",
            p,
            params={"after": after, "limit": limit, "type": type, "attempt": attempt},
            timeout=timeout,
        )
        items, nxt = _event_page(self._client, response)

        def fetch(cursor: str) -> SyncPage[JobEvent]:
            return self.events(
                job, after=int(cursor), limit=limit, type=type, attempt=attempt, timeout=timeout
            )

        return SyncPage(items, nxt, fetch)

    def follow(
        self,
        job: str | Job,
        *,
        after: int | None = None,
        poll_interval: float = 1.0,
        timeout: float | None = None,
    ) -> Iterator[JobEvent]:
        """Yield the job's events as they come, until the job is done (then the last ones)."""
        job_id = _job_id(job)
        deadline = _Deadline(job_id, timeout)
        while True:
            done = self.get(job_id).done
            for event in self.events(job_id, after=after):
                after = event.id
                yield event
            if done:
                return
            self._client._sleep(deadline.next_sleep(poll_interval))

    def wait(
        self,
        job: str | Job,
        *,
        timeout: float | None = None,
        poll_interval: float = 1.0,
        progress: Progress = False,
        file: TextIO | None = None,
    ) -> Job:
        """Poll until the job is succeeded, failed or canceled, and return it (check
        ``job.status``). ``timeout`` (seconds, None: no limit) raises
        :class:`WaitTimeoutError`; the job goes on. ``progress=True`` draws a bar on stderr
        (tqdm when installed); a callable gets every polled :class:`Job` instead."""
        job_id = _job_id(job)
        deadline = _Deadline(job_id, timeout)
        watcher = _Watcher(job_id, progress, file)
        try:
            while True:
                current = self.get(job_id)
                watcher(current)
                if current.done:
                    return current
                self._client._sleep(deadline.next_sleep(poll_interval, current))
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
        key = idempotency_key or new_idempotency_key()
        return await self._call(
            "POST",
            "/jobs",
            Job,
            json=_create_body(kind, params, max_attempts, extra_body),
            headers={IDEMPOTENCY_HEADER: key},
            timeout=timeout,
        )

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
        return self._page("/jobs", Job, {"status": status, "kind": kind, "limit": limit}, timeout)

    async def cancel(self, job: str | Job, *, timeout: T = NOT_GIVEN) -> Job:
        return await self._call("POST", path("jobs", _job_id(job), "cancel"), Job, timeout=timeout)

    async def _events(
        self, job: str | Job, params: dict[str, Any], timeout: T
    ) -> AsyncPage[JobEvent]:
        p = path("jobs", _job_id(job), "events")
        response = await self._client.request("GET", p, params=params, timeout=timeout)
        items, nxt = _event_page(self._client, response)

        async def fetch(cursor: str) -> AsyncPage[JobEvent]:
            return await self._events(job, {**params, "after": int(cursor)}, timeout)

        return AsyncPage(items, nxt, fetch)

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
        params = {"after": after, "limit": limit, "type": type, "attempt": attempt}
        return AsyncPaginator(lambda: self._events(job, params, timeout))

    async def follow(
        self,
        job: str | Job,
        *,
        after: int | None = None,
        poll_interval: float = 1.0,
        timeout: float | None = None,
    ) -> AsyncIterator[JobEvent]:
        job_id = _job_id(job)
        deadline = _Deadline(job_id, timeout)
        while True:
            done = (await self.get(job_id)).done
            async for event in self.events(job_id, after=after):
                after = event.id
                yield event
            if done:
                return
            await self._client._sleep(deadline.next_sleep(poll_interval))

    async def wait(
        self,
        job: str | Job,
        *,
        timeout: float | None = None,
        poll_interval: float = 1.0,
        progress: Progress = False,
        file: TextIO | None = None,
    ) -> Job:
        job_id = _job_id(job)
        deadline = _Deadline(job_id, timeout)
        watcher = _Watcher(job_id, progress, file)
        try:
            while True:
                current = await self.get(job_id)
                watcher(current)
                if current.done:
                    return current
                await self._client._sleep(deadline.next_sleep(poll_interval, current))
        finally:
            watcher.close()
