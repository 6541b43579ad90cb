"""A worker thread's queue that knows how much of its work is still unfinished.

``put`` (any thread) counts an item; the worker ``get``s it and calls ``done`` once it is
handled (in a ``finally``); ``wait_until_idle`` blocks until every item put so far is done
(scripts, autopilots, tests). ``end`` queues the worker's stop marker (``None``), which is
not counted. One implementation for the procedure's and the planning service's workers.
"""

from __future__ import annotations

import queue
import threading
import time


class WorkQueue:
    def __init__(self):
        self._q: queue.Queue = queue.Queue()
        self._cv = threading.Condition()
        self._unfinished = 0

    def put(self, item) -> None:
        with self._cv:
            self._unfinished += 1
        self._q.put(item)

    def end(self) -> None:
        """The worker's stop marker: ``get`` returns None."""
        self._q.put(None)

    def get(self, timeout: float):
        """The next item; ``queue.Empty`` when none came within ``timeout`` s."""
        return self._q.get(timeout=timeout)

    def done(self) -> None:
        with self._cv:
            self._unfinished -= 1
            self._cv.notify_all()

    @property
    def unfinished(self) -> int:
        """Items put and not yet done (the backlog a soak watches)."""
        with self._cv:
            return self._unfinished

    def wait_until_idle(self, timeout: float) -> bool:
        """True once every item put so far is done; False after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        with self._cv:
            while self._unfinished:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True
