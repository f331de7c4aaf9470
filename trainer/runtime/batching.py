"""Dynamic batching: the same batched computation, asked for by concurrent threads, runs once.

A server answering many selections at once on one library does the same kind of work in each:
embed 1,000 CEM candidates with the same discriminator, roll candidates out through the same
dynamics model. One batch of B x 1,000 candidates costs far less than B batches of 1,000 (small
tensor operations are dominated by per-call overhead). ``trainer.common.batch.coalesce(key,
run_batch, item)`` is how the science code offers such a call: without an active ``Hub`` (the
CLI, the evaluation harness, tests) it is ``run_batch([item])[0]``; inside ``Hub.session()`` (the service, per
request thread) calls with the same key that arrive within a short window, or until the batch
is full, run as one ``run_batch(items)``, leader/follower style: the first caller waits for the
others, runs the batch, and hands every caller its own result. Nothing else changes: each
request still runs its own search with its own seed. ``Hub(cohorts=True)`` also lets requests
into their sessions in cohorts, so that the requests of one moment reach each batch together.

Errors stay per request: if the batch raises, every item is retried alone, so an item's error
reaches its own caller only. Cancellation stays per request: the batch stops only when every
caller in it has been cancelled (trainer.common.cancel.all_of), and a waiting caller whose own token
trips (deadline, client gone) stops waiting at once.
"""

from __future__ import annotations

import contextlib
import contextvars
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Hashable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from trainer.common import batch, cancel

log = logging.getLogger(__name__)

BatchFn = Callable[[Sequence[Any]], Sequence[Any]]

WAIT_POLL_S = 0.05  # how often a waiting caller looks at its own cancel token


@dataclass
class _Batch:
    wake: threading.Condition  # its leader waits on it (on the hub's lock)
    items: list[Any] = field(default_factory=list)
    tokens: list[cancel.CancelToken | None] = field(default_factory=list)
    results: list[Any] = field(default_factory=list)
    errors: list[BaseException | None] = field(default_factory=list)
    closed: bool = False
    leaderless: bool = False  # its leader gave up waiting: a follower takes over
    done: threading.Event = field(default_factory=threading.Event)


@dataclass(eq=False)
class _Cohort:
    """Requests that enter their sessions together (``Hub(cohorts=True)``)."""

    members: int = 0  # joined and not yet left
    started: bool = False
    created: float = field(default_factory=time.monotonic)


@dataclass(eq=False)
class _Ticket:
    """A request on its way to a session (``Hub.on_the_way``): counted once."""

    hub: Hub
    counted: bool = True

    def arrived(self) -> None:  # with the hub's lock held
        if self.counted:
            self.counted = False
            self.hub.incoming -= 1


@dataclass
class BatchStats:
    """Counts since start: calls, batches run, and items per batch (for metrics and benches)."""

    calls: int = 0
    batches: int = 0
    largest: int = 0


class _Coalescer:
    """One key's batches: at most one open batch at a time, joined until it closes."""

    def __init__(self, hub: Hub, key: Hashable, kind: str) -> None:
        self.hub = hub
        self.key = key
        self.kind = kind
        self.open: _Batch | None = None
        self.running = 0  # this key's batches being computed now

    def call(self, run_batch: BatchFn, item: Any) -> Any:
        hub = self.hub
        with hub.lock:
            batch = self.open
            leader = batch is None
            if batch is None:
                batch = self.open = _Batch(threading.Condition(hub.lock))
            index = len(batch.items)
            batch.items.append(item)
            batch.tokens.append(cancel.current())
            hub.joined()
            if len(batch.items) >= hub.max_batch:
                self._close(batch)
        try:
            if leader:
                with hub.lock:
                    self._lead(batch, index)
            return self._finish(batch, index, leader, run_batch)
        finally:
            with hub.lock:
                hub.in_batches -= 1

    def _finish(self, batch: _Batch, index: int, leader: bool, run_batch: BatchFn) -> Any:
        hub = self.hub
        while not leader and not batch.done.wait(WAIT_POLL_S):
            with hub.lock:
                if batch.leaderless:  # its leader's caller has gone
                    batch.leaderless = False
                    self._lead(batch, index)
                    leader = True
            if not leader:
                cancel.checkpoint()  # this caller's own deadline or disconnect
        if leader:
            try:
                self._run(batch, run_batch)
            finally:
                with hub.lock:
                    self.running -= 1
                    if self.open is not None:
                        self.open.wake.notify()  # the next batch's leader may go
                    elif not self.running:  # idle: keys (budgets, steps) must not pile up
                        hub.drop(self)
        error = batch.errors[index]
        if isinstance(error, cancel.Cancelled):  # shared by every caller: one copy each
            raise cancel.Cancelled(error.reason, error.elapsed_s) from None
        if error is not None:
            raise error
        return batch.results[index]

    def _lead(self, batch: _Batch, index: int) -> None:
        """Wait (holding the hub's lock) until the batch may run: it is full; or fewer than
        ``max_running`` of this key's batches are computing (what arrives meanwhile joins it,
        as in a model server's queue) and every request in a session is in a batch, this one
        or another (nobody else is on the way), or the window has passed. Alone, a request
        never waits. If the leader's own caller is cancelled meanwhile, it hands the batch to
        one of its followers and raises ``Cancelled``."""
        hub = self.hub
        own = batch.tokens[index]
        deadline = time.monotonic() + hub.window_s
        while not batch.closed:
            if self.running >= hub.max_running:
                deadline = time.monotonic() + hub.window_s
                batch.wake.wait(WAIT_POLL_S)
            elif hub.in_batches >= hub.active:  # nobody else is on the way
                break
            else:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                batch.wake.wait(min(left, WAIT_POLL_S))
            if own is not None and own.tripped():
                self._abdicate(batch)
                own.check()  # raises
        self._close(batch)
        self.running += 1

    def _abdicate(self, batch: _Batch) -> None:
        """The leader stops waiting (lock held): a follower leads, or, with none, the batch
        goes. Its item stays in the batch, whose result nobody reads."""
        if len(batch.items) > 1:
            batch.leaderless = True
            return
        self._close(batch)  # nobody else waits on it
        if not self.running:
            self.hub.drop(self)

    def _close(self, batch: _Batch) -> None:
        batch.closed = True
        if self.open is batch:
            self.open = None

    def _run(self, batch: _Batch, run_batch: BatchFn) -> None:
        n = len(batch.items)
        try:
            # Stopped only when every caller in the batch has been: one caller's deadline must
            # not stop the others' work.
            outputs = _under(cancel.all_of(batch.tokens), run_batch, batch.items)
            batch.results, batch.errors = list(outputs), [None] * n
        except Exception as e:  # noqa: BLE001 - handed over, or retried one by one
            batch.results, batch.errors = [None] * n, [e] * n
            if n > 1 and not isinstance(e, cancel.Cancelled):
                log.debug("a batch of %d failed (%s); running its items one by one", n, e)
                for i, (item, token) in enumerate(zip(batch.items, batch.tokens, strict=True)):
                    try:
                        batch.results[i] = _under(token, run_batch, [item])[0]
                        batch.errors[i] = None
                    except Exception as err:  # noqa: BLE001 - handed to the item's own caller
                        batch.errors[i] = err
        finally:
            self.hub.record(self.kind, n)
            batch.done.set()


def _under(
    token: cancel.CancelToken | None, run_batch: BatchFn, items: Sequence[Any]
) -> Sequence[Any]:
    """``run_batch(items)`` in a context of its own, under ``token`` (None: none)."""

    def run() -> Sequence[Any]:
        with cancel.cancellable(token) if token is not None else contextlib.nullcontext():
            outputs = run_batch(items)
        if len(outputs) != len(items):
            raise RuntimeError(f"a batch of {len(items)} gave {len(outputs)} results")
        return outputs

    return contextvars.Context().run(run)


class Hub:
    """One process's batching: a coalescer per key, and how many requests are in a session.

    ``window_s`` is the longest a batch's first caller waits for others; ``max_batch`` closes a
    batch early. ``active`` (the requests inside ``session()``) lets a batch close without
    waiting: as soon as every active request is inside a batch, since then nobody else can
    join it soon (a lone request never waits). While ``max_running`` batches of a key are being
    computed (one per core the process may use: each runs on one thread), its next batch keeps
    filling.

    With ``cohorts``, sessions start in cohorts: while ``max_running`` cohorts are in their
    sessions, new requests wait at the door and then enter together (at most ``max_batch``),
    with the requests still on their way (``on_the_way``, at most ``window_s`` more). Without
    it, requests meet their batches at different stages (one running its search, the next
    its rollouts) and the batches stay small; a cohort meets every batch together.
    """

    def __init__(
        self,
        window_s: float = 0.1,
        max_batch: int = 16,
        on_batch: Callable[[str, int], None] | None = None,
        max_running: int = 1,
        cohorts: bool = False,
    ) -> None:
        if window_s < 0 or max_batch < 1 or max_running < 1:
            raise ValueError("need window_s >= 0, max_batch >= 1 and max_running >= 1")
        self.max_running = max_running
        self.window_s = window_s
        self.max_batch = max_batch
        self.lock = threading.Lock()
        self.active = 0
        self.stats = BatchStats()
        self.by_kind: dict[str, BatchStats] = {}
        self.on_batch = on_batch  # told each batch's kind and size (the service's metrics)
        self._coalescers: dict[Hashable, _Coalescer] = {}
        self.in_batches = 0  # active requests inside a coalesce call (waiting or computing)
        self.cohorts = cohorts
        self._gate = threading.Condition(self.lock)
        self._queue: deque[_Cohort] = deque()  # cohorts waiting to start, oldest first
        self._cohorts_running = 0
        self._freed_at = 0.0  # when a running cohort last ended
        self.incoming = 0  # requests on their way to a session (on_the_way)

    def joined(self) -> None:
        """A request entered a batch (call with the lock held): a leader whose batch waits
        only for requests that are all in batches now may close it."""
        self.in_batches += 1
        self._wake_leaders()

    def _wake_leaders(self) -> None:
        for c in self._coalescers.values():
            if c.open is not None:
                c.open.wake.notify()

    @contextmanager
    def session(self) -> Iterator[Hub]:
        """Run the block with this hub active: its ``coalesce`` calls may batch with others'."""
        with self.lock:
            ticket = _ticket.get()
            if ticket is not None and ticket.hub is self:
                ticket.arrived()
            cohort = self._admit() if self.cohorts else None
            if cohort is None:
                self.active += 1
        try:
            with batch.installed(self):
                yield self
        finally:
            with self.lock:
                self.active -= 1
                if cohort is not None:
                    self._leave(cohort)
                self._wake_leaders()  # a leader may have been waiting for this request

    def _admit(self) -> _Cohort:
        """Wait (lock held) until this request's cohort starts. A cohort starts once fewer than
        ``max_running`` are running, with every request that is on its way to a session
        (``incoming``) or, failing that, after the window: so the requests of one moment run
        their batches together instead of in a large cohort and a straggler's."""
        if not self._queue or self._queue[-1].members >= self.max_batch:
            self._queue.append(_Cohort())
        cohort = self._queue[-1]
        cohort.members += 1
        self._gate.notify_all()  # the head cohort may have been waiting for this request
        try:
            while not cohort.started:
                if cohort is self._queue[0] and self._cohorts_running < self.max_running:
                    since = max(self._freed_at, cohort.created)
                    left = since + self.window_s - time.monotonic()
                    if self.incoming <= 0 or left <= 0:
                        self._start(cohort)
                        break
                    self._gate.wait(min(left, WAIT_POLL_S))
                else:
                    self._gate.wait(WAIT_POLL_S)
                cancel.checkpoint()  # this caller's own deadline or disconnect
        except BaseException:
            if cohort.started:  # started as it gave up: counted among the active
                self.active -= 1
                self._leave(cohort)
            else:
                cohort.members -= 1
                if not cohort.members:
                    self._queue.remove(cohort)
                self._gate.notify_all()
            raise
        return cohort

    def _start(self, cohort: _Cohort) -> None:
        self._queue.remove(cohort)
        cohort.started = True
        self._cohorts_running += 1
        self.active += cohort.members
        self._gate.notify_all()

    def _leave(self, cohort: _Cohort) -> None:
        cohort.members -= 1
        if cohort.members:
            return
        self._cohorts_running -= 1
        self._freed_at = time.monotonic()
        self._gate.notify_all()

    @contextmanager
    def on_the_way(self) -> Iterator[None]:
        """Count the block's request as on its way to a session (its checks and lookups before
        the search): a cohort about to start waits for it, at most the window."""
        ticket = _Ticket(self)
        with self.lock:
            self.incoming += 1
        reset = _ticket.set(ticket)
        try:
            yield
        finally:
            _ticket.reset(reset)
            with self.lock:
                ticket.arrived()
                self._gate.notify_all()

    def call(self, key: Hashable, run_batch: BatchFn, item: Any) -> Any:
        """``trainer.common.batch.Batcher``: run ``item`` in this key's next batch."""
        return self.coalescer(key).call(run_batch, item)

    def coalescer(self, key: Hashable) -> _Coalescer:
        with self.lock:
            found = self._coalescers.get(key)
            if found is None:
                kind = str(key[0]) if isinstance(key, tuple) and key else str(key)
                found = self._coalescers[key] = _Coalescer(self, key, kind)
            return found

    def drop(self, coalescer: _Coalescer) -> None:
        """Forget an idle coalescer (call with the lock held); its key starts afresh."""
        if self._coalescers.get(coalescer.key) is coalescer:
            del self._coalescers[coalescer.key]

    def record(self, kind: str, size: int) -> None:
        with self.lock:
            for stats in (self.stats, self.by_kind.setdefault(kind, BatchStats())):
                stats.calls += size
                stats.batches += 1
                stats.largest = max(stats.largest, size)
        if self.on_batch is not None:
            self.on_batch(kind, size)


_ticket: contextvars.ContextVar[_Ticket | None] = contextvars.ContextVar(
    "skillmatch_batching_ticket", default=None
)
