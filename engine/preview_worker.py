"""Latest-wins render worker: one slot, one thread; a newer request replaces one not started.

The engine thread's preview worker (it decides coarse vs full quality itself). ``submit`` never
blocks and never queues: the pending request is overwritten (counted in ``superseded``);
``cancel()`` drops it (the preview froze). Results go to ``on_done`` **on the worker
thread**; the engine re-posts them to its own thread. Any thread may call submit/cancel.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from engine import thread_priority


@dataclass(frozen=True, eq=False)
class RenderRequest:
    request_id: int
    T_pre_source: Any          # RigidTransform
    still: bool
    t_request: float
    t_tracking: float


@dataclass(frozen=True, eq=False)
class RenderResult:
    request: RenderRequest
    image: np.ndarray | None
    error: BaseException | None
    render_s: float


class LatestWinsWorker:
    """Runs ``render(T_pre_source, still) -> image`` for the newest request only."""

    def __init__(self, render: Callable[[Any, bool], np.ndarray],
                 on_done: Callable[[RenderResult], None], name: str = "preview-render"):
        self._render, self._on_done, self._name = render, on_done, name
        self._cv = threading.Condition()
        self._pending: RenderRequest | None = None
        self._busy = False
        self._stop = False
        self._thread: threading.Thread | None = None
        self.superseded = 0
        self.rendered = 0

    def start(self) -> None:
        if self._thread is None:
            self._stop = False
            self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
            self._thread.start()

    def stop(self, timeout: float = 2.0) -> bool:
        """Stop after the render in progress (if any); True if the thread ended in time."""
        with self._cv:
            self._stop = True
            self._pending = None
            self._cv.notify_all()
        if self._thread is None:
            return True
        self._thread.join(timeout)
        alive = self._thread.is_alive()
        self._thread = None if not alive else self._thread
        return not alive

    def submit(self, req: RenderRequest) -> None:
        with self._cv:
            if self._pending is not None:
                self.superseded += 1
            self._pending = req
            self._cv.notify_all()

    def cancel(self) -> None:
        with self._cv:
            if self._pending is not None:
                self.superseded += 1
            self._pending = None

    @property
    def idle(self) -> bool:
        with self._cv:
            return self._pending is None and not self._busy

    def _run(self) -> None:
        thread_priority.background()          # yield the cores to the GUI and tracking threads
        while True:
            with self._cv:
                while self._pending is None and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                req, self._pending, self._busy = self._pending, None, True
            t0 = time.perf_counter()
            try:
                img, err = self._render(req.T_pre_source, req.still), None
            except Exception as exc:   # reported as an ErrorEvent by the engine
                img, err = None, exc
            result = RenderResult(req, img, err, time.perf_counter() - t0)
            try:
                self._on_done(result)
            finally:
                with self._cv:
                    self._busy = False
                    self.rendered += 1
                    self._cv.notify_all()
