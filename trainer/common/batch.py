"""Batchable calls: how the science offers a computation that concurrent callers may share.

``coalesce(key, run_batch, item)`` is ``run_batch([item])[0]`` unless a batcher is installed in
the running context (the service's ``trainer.runtime.batching.Hub``, per request thread); then
calls with the same key may run as one ``run_batch(items)``. ``key`` must identify everything
``run_batch`` closes over that is not in the items (the network, the steps), so that only
compatible calls join. The science never needs to know whether a batcher is there.
"""

from __future__ import annotations

import contextvars
from collections.abc import Callable, Hashable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, Protocol, TypeVar

In = TypeVar("In")
Out = TypeVar("Out")


class Batcher(Protocol):
    """What the runtime installs: runs ``run_batch`` over this item and compatible others."""

    def call(
        self, key: Hashable, run_batch: Callable[[Sequence[Any]], Sequence[Any]], item: Any
    ) -> Any: ...


_current: contextvars.ContextVar[Batcher | None] = contextvars.ContextVar(
    "skillmatch_batcher", default=None
)


def current() -> Batcher | None:
    """The batcher the running code's calls go to, if any."""
    return _current.get()


@contextmanager
def installed(batcher: Batcher) -> Iterator[None]:
    """Run the block with ``batcher`` taking its ``coalesce`` calls."""
    reset = _current.set(batcher)
    try:
        yield
    finally:
        _current.reset(reset)


def coalesce(key: Hashable, run_batch: Callable[[Sequence[In]], Sequence[Out]], item: In) -> Out:
    """``run_batch([item])[0]``, or batched with concurrent calls of the same key where a
    batcher is installed (see the module doc)."""
    batcher = _current.get()
    if batcher is None:
        return run_batch([item])[0]
    result: Out = batcher.call(key, run_batch, item)
    return result
