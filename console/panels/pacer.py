"""Paint the latest of a stream at most ``hz`` times a second, never dropping the last one.

Events that arrive at tracker rate (the guidance numbers, the shots' live trajectory) would
repaint large widgets 30-60 times a second. ``offer(item)`` paints at once when the last
paint is older than ``1/hz`` (or ``at_once``), else keeps the item and paints the latest one
when the interval ends. ``cancel()`` drops what waits (a panel hidden, a controller detached).
GUI thread only.
"""

from __future__ import annotations

import time
from typing import Callable

from PySide6.QtCore import QObject, QTimer


class Pacer(QObject):
    def __init__(self, hz: float, paint: Callable[[object], None], parent=None):
        super().__init__(parent)
        self.interval_s = 1.0 / hz
        self._paint = paint
        self._waiting, self._has_waiting, self._painted_at = None, False, float("-inf")
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.timeout.connect(self._flush)

    def offer(self, item, at_once: bool = False) -> None:
        wait = self._painted_at + self.interval_s - time.monotonic()
        if at_once or wait <= 0:
            self._paint_now(item)
            return
        self._waiting, self._has_waiting = item, True
        if not self._timer.isActive():
            self._timer.start(max(1, int(wait * 1000)))

    def cancel(self) -> None:
        self._timer.stop()
        self._waiting, self._has_waiting = None, False

    def _flush(self) -> None:
        if self._has_waiting:
            self._paint_now(self._waiting)

    def _paint_now(self, item) -> None:
        self.cancel()
        self._painted_at = time.monotonic()
        self._paint(item)
