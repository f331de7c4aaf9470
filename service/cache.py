"""Thread-safe LRU caches with single-flight creation.

Requests run in a thread pool, so sixteen concurrent requests for a cold key must build the
value once (the others wait for it), not sixteen times.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class LRUCache(Generic[K, V]):
    def __init__(
        self,
        maxsize: int,
        on_hit: Callable[[], None] | None = None,
        on_miss: Callable[[], None] | None = None,
    ) -> None:
        if maxsize < 1:
            raise ValueError("maxsize must be >= 1")
        self.maxsize = maxsize
        self._data: OrderedDict[K, V] = OrderedDict()
        self._lock = threading.Lock()
        self._building: dict[K, threading.Lock] = {}
        self._on_hit = on_hit
        self._on_miss = on_miss

    def __len__(self) -> int:
        with self._lock:
            return len(self._data)

    def get(self, key: K) -> V | None:
        with self._lock:
            if key in self._data:
                self._data.move_to_end(key)
                return self._data[key]
        return None

    def put(self, key: K, value: V) -> None:
        with self._lock:
            self._data[key] = value
            self._data.move_to_end(key)
            while len(self._data) > self.maxsize:
                self._data.popitem(last=False)

    def discard(self, key: K) -> None:
        with self._lock:
            self._data.pop(key, None)

    def clear(self) -> None:
        with self._lock:
            self._data.clear()

    def _hit(self, key: K) -> V | None:
        """The cached value, counted as a hit; None (not counted) when absent."""
        value = self.get(key)
        if value is not None and self._on_hit:
            self._on_hit()
        return value

    def get_or_create(self, key: K, factory: Callable[[], V]) -> tuple[V, bool]:
        """The cached value (and True), or ``factory()`` stored and returned (and False).

        Only one thread runs the factory for a key; an exception is raised to every waiter
        of that attempt (the next call tries again).
        """
        value = self._hit(key)
        if value is not None:
            return value, True
        with self._lock:
            build_lock = self._building.setdefault(key, threading.Lock())
        with build_lock:
            value = self._hit(key)  # built by the thread we waited for
            if value is not None:
                return value, True
            if self._on_miss:
                self._on_miss()
            try:
                value = factory()
                self.put(key, value)
            finally:
                with self._lock:
                    self._building.pop(key, None)
            return value, False
