"""Cooperative cancellation of long computations: a deadline, or a caller that gave up.

Search, rollout and canonicalisation loops call ``checkpoint()`` once per iteration (cheap: a
context-variable read and a clock read). It does nothing unless the running code was entered
under ``cancellable(token)``; then it raises ``Cancelled`` once the token's deadline has passed
or someone called ``token.cancel()`` (from any thread). The work itself stops, so an abandoned
request frees its CPU instead of running on in a thread nobody waits for.
"""

from __future__ import annotations

import contextvars
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager


class Cancelled(Exception):
    """The computation was stopped: ``reason`` is "deadline" or what ``cancel`` was told."""

    def __init__(self, reason: str, elapsed_s: float) -> None:
        super().__init__(f"stopped after {elapsed_s:.1f} s: {reason}")
        self.reason = reason
        self.elapsed_s = elapsed_s


class CancelToken:
    """A deadline (seconds from now; None: none) and a cancel flag that any thread may set."""

    def __init__(self, timeout_s: float | None = None) -> None:
        self.started = time.monotonic()
        self.deadline = None if timeout_s is None else self.started + timeout_s
        self._cancelled = threading.Event()
        self._reason = ""

    def cancel(self, reason: str) -> None:
        self._reason = reason
        self._cancelled.set()

    @property
    def remaining_s(self) -> float | None:
        return None if self.deadline is None else self.deadline - time.monotonic()

    def tripped(self) -> bool:
        """Whether ``check`` would raise (cancelled, or past its deadline)."""
        try:
            self.check()
        except Cancelled:
            return True
        return False

    def check(self) -> None:
        if self._cancelled.is_set():
            raise Cancelled(self._reason, time.monotonic() - self.started)
        if self.deadline is not None and time.monotonic() > self.deadline:
            raise Cancelled("deadline", time.monotonic() - self.started)


_current: contextvars.ContextVar[CancelToken | None] = contextvars.ContextVar(
    "skillmatch_cancel_token", default=None
)


def current() -> CancelToken | None:
    """The token the running code obeys, if any."""
    return _current.get()


class AllOf(CancelToken):
    """Says stop only once every one of its tokens does (work shared by several callers)."""

    def __init__(self, tokens: list[CancelToken]) -> None:
        super().__init__()
        self.tokens = tokens

    def check(self) -> None:
        first: Cancelled | None = None
        for token in self.tokens:
            try:
                token.check()
            except Cancelled as e:
                first = first or e
                continue
            return  # one caller still wants the result
        if first is not None:
            raise first


def all_of(tokens: list[CancelToken | None]) -> CancelToken | None:
    """A token for work shared by callers with these tokens: None (never stopped) if any
    caller has none, the token itself for one caller, else ``AllOf``."""
    if not tokens or any(t is None for t in tokens):
        return None
    known = [t for t in tokens if t is not None]
    return known[0] if len(known) == 1 else AllOf(known)


def checkpoint() -> None:
    """Raise ``Cancelled`` if the current computation's token says stop; else nothing."""
    token = _current.get()
    if token is not None:
        token.check()


@contextmanager
def cancellable(token: CancelToken) -> Iterator[CancelToken]:
    """Run the block under ``token``: every ``checkpoint()`` inside it (same thread or context)
    obeys it. Checks once on entry, so work that waited past its deadline never starts."""
    reset = _current.set(token)
    try:
        token.check()
        yield token
    finally:
        _current.reset(reset)
