"""The callbacks of an owner of one changing value (the registration, the plans).

``add(cb)`` returns the function that removes it again; ``notify(value)`` calls every callback
added so far, on the caller's thread, outside any lock of the owner (a callback may read the
owner or queue work); ``snapshot()`` for an owner that calls them itself (the engine and the
procedure catch each subscriber's failure). One implementation for the registration's and the
plans' owners, the engine thread's events and the procedure's.
"""

from __future__ import annotations

import threading
from typing import Callable, Generic, TypeVar

T = TypeVar("T")


class Subscribers(Generic[T]):
    def __init__(self):
        self._lock = threading.Lock()
        self._subs: list[Callable[[T], None]] = []

    def add(self, cb: Callable[[T], None]) -> Callable[[], None]:
        with self._lock:
            self._subs.append(cb)

        def remove():
            with self._lock:
                if cb in self._subs:
                    self._subs.remove(cb)
        return remove

    def snapshot(self) -> list[Callable[[T], None]]:
        """The callbacks added so far (a copy: safe to call while others add or remove)."""
        with self._lock:
            return list(self._subs)

    def notify(self, value: T) -> None:
        for cb in self.snapshot():
            cb(value)
