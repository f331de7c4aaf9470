"""Dynamic batching: the same batched computation, asked for by concurrent threads, runs once.

A server answering many selections at once on one library does the same kind of work in each:
embed 1,000 CEM candidates with the same discriminator, roll candidates out through the same
dynamics model. One batch of B x 1,000 candidates costs far less than B batches of 1,000 (small
tensor operations are dominated by per-call overhead). ``coalesce(key, run_batch, item)`` is how
the science code offers such a call: without an active ``Hub`` (the CLI, the evaluation
harness, tests) it is ``run_batch([item])[0]``; inside ``Hub.session()`` (the service, per
request thread) calls with the same key that arrive within a short window, or until the batch
is full, run as one ``run_batch(items)``, leader/follower style: the first caller waits for the
others, runs the batch, and hands every caller its own result. Nothing else changes: each
request still runs its own search with its own seed.

Errors stay per request: if the batch raises, every item is retried alone, so an item's error
reaches its own caller only. Cancellation stays per request: the batch stops only when every
caller in it has been cancelled (trainer.cancel.all_of), and a waiting caller whose own token
trips (deadline, client gone) stops waiting at once.
"""

from __future__ import annotations

import contextvars
import logging
import threading
import time
from collections.abc import Callable, Hashable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, TypeVar

from trainer import cancel

log = logging.getLogger(__name__)

In = TypeVar("In")
Out = TypeVar("Out")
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
    done: threading.Event = field(default_factory=threading.Event)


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
            if len(batch.items) >= hub.max_batch:
                self._close(batch)
            if leader:
                self._lead(batch)
            else:
                batch.wake.notify()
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
        else:
            while not batch.done.wait(WAIT_POLL_S):
                cancel.checkpoint()  # this caller's own deadline or disconnect
        error = batch.errors[index]
        if isinstance(error, cancel.Cancelled):  # shared by every caller: one copy each
            raise cancel.Cancelled(error.reason, error.elapsed_s) from None
        if error is not None:
            raise error
        return batch.results[index]

    def _lead(self, batch: _Batch) -> None:
        """Wait (holding the hub's lock) until the batch may run: it is full or every request
        in a session has joined it, else once fewer than ``max_running`` of this key's batches
        are computing (what arrives meanwhile joins it, as in a model server's queue) and the
        window has passed. Alone, a request never waits."""
        hub = self.hub
        deadline = time.monotonic() + hub.window_s
        while not batch.closed and len(batch.items) < hub.active:
            if self.running >= hub.max_running:
                deadline = time.monotonic() + hub.window_s
                batch.wake.wait()
                continue
            left = deadline - time.monotonic()
            if left <= 0:
                break
            batch.wake.wait(left)
        self._close(batch)
        self.running += 1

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
        if token is None:
            return _run_batch(run_batch, items)
        with cancel.cancellable(token):
            return _run_batch(run_batch, items)

    return contextvars.Context().run(run)


def _run_batch(run_batch: BatchFn, items: Sequence[Any]) -> Sequence[Any]:
    outputs = run_batch(items)
    if len(outputs) != len(items):
        raise RuntimeError(f"a batch of {len(items)} gave {len(outputs)} results")
    return outputs


class Hub:
    """One process's batching: a coalescer per key, and how many requests are in a session.

    ``window_s`` is how long a batch's first caller waits for others; ``max_batch`` closes a
    batch early. ``active`` (the requests inside ``session()``) lets a lone request skip the
    wait: a batch closes as soon as every active request has joined it. While ``max_running``
    batches of a key are being computed (one per core the process may use: each runs on one
    thread), its next batch keeps filling.
    """

    def __init__(
        self,
        window_s: float = 0.002,
        max_batch: int = 16,
        on_batch: Callable[[str, int], None] | None = None,
        max_running: int = 1,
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

    @contextmanager
    def session(self) -> Iterator[Hub]:
        """Run the block with this hub active: its ``coalesce`` calls may batch with others'."""
        with self.lock:
            self.active += 1
        reset = _current.set(self)
        try:
            yield self
        finally:
            _current.reset(reset)
            with self.lock:
                self.active -= 1
                for c in self._coalescers.values():  # a leader waiting for this request
                    if c.open is not None:
                        c.open.wake.notify()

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


_current: contextvars.ContextVar[Hub | None] = contextvars.ContextVar(
    "skillmatch_batching_hub", default=None
)


def coalesce(key: Hashable, run_batch: Callable[[Sequence[In]], Sequence[Out]], item: In) -> Out:
    """``run_batch([item])[0]``, batched with concurrent calls of the same key where a hub is
    active (see the module doc). ``key`` must identify everything ``run_batch`` closes over
    that is not in the items (the network, the steps), so that only compatible calls join."""
    hub = _current.get()
    if hub is None:
        return run_batch([item])[0]
    result: Out = hub.coalescer(key).call(run_batch, item)
    return result
