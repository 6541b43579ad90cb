"""The callbacks of an owner of one changing value (the registration, the plans).

``add(cb)`` returns the function that removes it again; ``notify(value)`` calls every callback
added so far, on the caller's thread, outside any lock of the owner (a callback may read the
owner or queue work). One implementation for engine/registration_state.py and
engine/plan_state.py.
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

    def notify(self, value: T) -> None:
        with self._lock:
            subs = list(self._subs)
        for cb in subs:
            cb(value)
