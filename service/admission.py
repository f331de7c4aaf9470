"""Admission of CPU-bound requests (/select, landscapes): a bounded queue, a deadline, and
cancellation when the client goes away.

At most ``select_concurrency`` run at once (worker threads); at most ``select_queue`` more wait
for a slot, and a request beyond that gets 429 with Retry-After at once. Every request runs
under a ``trainer.common.cancel.CancelToken`` whose deadline (``select_timeout_s``) counts from its
arrival, queueing included: the search and rollout loops check it, so the work itself stops
and the client gets 504. A client that disconnects cancels its token the same way.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any, TypeVar

import anyio
from starlette.requests import Request

from service.errors import ServiceError
from service.metrics import Metrics
from trainer.common.cancel import Cancelled, CancelToken, cancellable

log = logging.getLogger(__name__)

T = TypeVar("T")

DISCONNECT_POLL_S = 0.25
CLIENT_GONE = "client disconnected"


class Busy(ServiceError):
    status_code = 429
    code = "too_many_requests"


class DeadlineExceeded(ServiceError):
    status_code = 504
    code = "deadline_exceeded"


class ClientGone(ServiceError):
    status_code = 499  # nginx's "client closed request": nobody reads it
    code = "client_disconnected"


@dataclass
class Admission:
    """One process's gate; build it inside the event loop (the limiter needs one)."""

    slots: int
    max_waiting: int
    timeout_s: float
    metrics: Metrics | None = None
    waiting: int = 0

    def __post_init__(self) -> None:
        self.limiter = anyio.CapacityLimiter(self.slots)
        if self.metrics is not None:
            self.metrics.cpu_running.set_function(lambda: self.running)
            self.metrics.cpu_waiting.set_function(lambda: self.waiting)

    def stopped(self, reason: str) -> None:
        if self.metrics is not None:
            self.metrics.cpu_stopped.labels(reason).inc()

    @property
    def running(self) -> int:
        return int(self.limiter.borrowed_tokens)


def _run_under(token: CancelToken, fn: Callable[..., T], *args: Any) -> T:
    with cancellable(token):
        return fn(*args)


async def _watch_disconnect(request: Request, token: CancelToken) -> None:
    while True:
        if await request.is_disconnected():
            token.cancel(CLIENT_GONE)
            return
        await anyio.sleep(DISCONNECT_POLL_S)


def _stopped(e: Cancelled, timeout_s: float, what: str) -> ServiceError:
    if e.reason == CLIENT_GONE:
        log.info("%s cancelled after %.1f s: the client disconnected", what, e.elapsed_s)
        return ClientGone(f"the client disconnected; the {what} was stopped")
    return DeadlineExceeded(
        f"the {what} ran past its deadline of {timeout_s:g} s (SKILLMATCH_SELECT_TIMEOUT_S) "
        "and was stopped; ask for less work (a smaller budget, fewer samples or steps)",
        detail={"timeout_s": timeout_s, "elapsed_s": round(e.elapsed_s, 3)},
        # The same request would run out of time again: the SDK must not retry it.
        headers={"x-should-retry": "false"},
    )


async def run_admitted(
    admission: Admission, request: Request | None, what: str, fn: Callable[..., T], *args: Any
) -> T:
    """Run ``fn(*args)`` in a worker thread under the gate, the deadline and the client."""
    token = CancelToken(admission.timeout_s)
    if admission.limiter.available_tokens < 1 and admission.waiting >= admission.max_waiting:
        if admission.metrics is not None:
            admission.metrics.cpu_refused.inc()
        raise Busy(
            f"the server is busy: {admission.running} {what}s are running and "
            f"{admission.waiting} waiting (SKILLMATCH_SELECT_QUEUE); retry shortly",
            headers={"Retry-After": "1"},
        )
    admission.waiting += 1
    try:
        with anyio.move_on_after(max(0.0, token.remaining_s or math.inf)) as waited:
            await admission.limiter.acquire()
    finally:
        admission.waiting -= 1
    if waited.cancelled_caught:
        admission.stopped("deadline")
        raise _stopped(Cancelled("deadline", admission.timeout_s), admission.timeout_s, what)
    outcome: list[Any] = []
    try:
        # Exceptions stay out of the task group (anyio would wrap them in an ExceptionGroup).
        async with anyio.create_task_group() as tg:
            if request is not None:
                tg.start_soon(_watch_disconnect, request, token)
            try:
                # Not abandoned on cancellation: the slot is freed when the thread stops,
                # which the token makes it do at its next checkpoint.
                call = partial(_run_under, token, fn, *args)
                outcome.append(await anyio.to_thread.run_sync(_capture(call)))
            finally:
                tg.cancel_scope.cancel()
    finally:
        admission.limiter.release()
    value, error = outcome[0]
    if isinstance(error, Cancelled):
        admission.stopped("client" if error.reason == CLIENT_GONE else "deadline")
        raise _stopped(error, admission.timeout_s, what) from None
    if error is not None:
        raise error
    return value


def _capture(call: Callable[[], T]) -> Callable[[], tuple[T | None, BaseException | None]]:
    def run() -> tuple[T | None, BaseException | None]:
        try:
            return call(), None
        except Exception as e:  # re-raised by the caller, outside the task group
            return None, e

    return run
