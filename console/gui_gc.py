"""Python's cyclic garbage collector runs on the GUI thread only.

The collector runs on whichever thread happens to allocate when its thresholds are crossed. If
that is an engine thread and the garbage holds a Qt object, Qt's destructor runs there while
the GUI thread may be deleting widgets itself: a deadlock (measured in CI: the engine thread in
``QMenu::~QMenu`` waiting for the GIL, the GUI thread in ``QObject::~QObject`` waiting for the
mutex the engine thread held; the suite hung for 90 minutes) or a crash. This is pyqtgraph's
recipe (``pyqtgraph.util.garbage_collector``): automatic collection off, the same generational
collections from a timer on the GUI thread. Added here: :func:`freeze` once the console is up,
so that the start-up's ~340 000 long-lived objects (Qt, VTK, torch, numba) leave the collector's
generations and a full pass costs milliseconds instead of ~170 ms of frozen GUI.

Reference counting still frees everything that is not in a cycle, at once, on any thread;
only cycles wait for the timer (``INTERVAL_MS``).
"""

from __future__ import annotations

import gc
import time

INTERVAL_MS = 500


def collect_due() -> float:
    """Run the collections Python's automatic collector would run now; milliseconds spent."""
    t0 = time.perf_counter()
    th0, th1, th2 = gc.get_threshold()
    n0, n1, n2 = gc.get_count()
    if n0 > th0:
        gen = 2 if (n1 > th1 and n2 > th2) else 1 if n1 > th1 else 0
        gc.collect(gen)
    return (time.perf_counter() - t0) * 1e3


class GuiThreadCollector:
    """Installed once per QApplication (:func:`install`); ``longest_ms``: the longest pass."""

    def __init__(self, app):
        from PySide6.QtCore import QTimer

        gc.disable()
        self.longest_ms = 0.0
        self.passes = 0
        self.timer = QTimer(app)
        self.timer.timeout.connect(self.check)
        self.timer.start(INTERVAL_MS)

    def check(self) -> None:
        ms = collect_due()
        self.passes += 1
        self.longest_ms = max(self.longest_ms, ms)


def install(app) -> GuiThreadCollector:
    """The app's collector (made on the first call)."""
    gcol = getattr(app, "_xg_gc", None)
    if gcol is None:
        gcol = GuiThreadCollector(app)
        app._xg_gc = gcol
    return gcol


def freeze() -> None:
    """Collect once, then move every object alive now out of the collector's generations
    (``gc.freeze``): call when the console is up (CT, surface, stack)."""
    gc.collect()
    gc.freeze()
