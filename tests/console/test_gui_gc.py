"""Python's cyclic collector never runs on an engine thread once the console's app exists:
a Qt object in a cycle freed there runs Qt's destructor off the GUI thread (a deadlock in CI)."""

import gc
import threading
import time

from console import gui_gc
from console.app import make_app


class Cycle:
    def __init__(self):
        self.me = self


def test_collections_run_on_the_gui_thread_only(qtbot):
    from PySide6.QtWidgets import QApplication, QLabel

    app = make_app()
    assert not gc.isenabled() and getattr(app, "_xg_gc", None) is not None
    seen = []

    def cb(phase, info):
        if phase == "start":
            seen.append((threading.current_thread() is threading.main_thread(), info["generation"]))

    gc.callbacks.append(cb)
    try:
        holder = Cycle()
        holder.widget = QLabel("in a cycle")           # the kind of garbage that deadlocked
        del holder
        th0 = gc.get_threshold()[0]

        def churn():                                   # an engine thread allocating cycles
            keep = [Cycle() for _ in range(50 * th0)]
            del keep

        t = threading.Thread(target=churn)
        t.start()
        t.join(10)
        off_main = [g for on_main, g in seen if not on_main]
        assert off_main == [], f"collections ran on the engine thread: generations {off_main}"
        deadline = time.monotonic() + 3 * gui_gc.INTERVAL_MS / 1e3
        while not seen and time.monotonic() < deadline:
            QApplication.processEvents()
            time.sleep(0.02)
        assert seen and all(on_main for on_main, _ in seen)   # the timer collected, here
    finally:
        gc.callbacks.remove(cb)


def test_collect_due_runs_the_generation_that_is_due():
    was = gc.isenabled()
    gc.disable()
    ran = []
    cb = lambda phase, info: ran.append(info["generation"]) if phase == "start" else None   # noqa: E731
    gc.callbacks.append(cb)
    try:
        gc.collect()
        gui_gc.collect_due()
        assert ran == [2]                              # the explicit full pass only: nothing due after it
        ran.clear()
        junk = [Cycle() for _ in range(2 * gc.get_threshold()[0])]
        del junk
        gui_gc.collect_due()
        assert ran and ran[0] in (0, 1)                # the young generation was due
    finally:
        gc.callbacks.remove(cb)
        if was:
            gc.enable()
