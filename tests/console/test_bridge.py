"""Engine events posted from another thread arrive on the GUI thread, high-rate ones coalesced."""

import threading
from dataclasses import dataclass

from PySide6.QtCore import QThread
from PySide6.QtWidgets import QApplication

from console.app import make_app
from console.bridge import EngineBridge


@dataclass(frozen=True)
class Tick:
    n: int


@dataclass(frozen=True)
class Shot:
    n: int


def test_events_arrive_on_gui_thread_and_ticks_coalesce(qtbot):
    """The engine posts while the GUI loop runs: a burst posted while the GUI is busy in a
    handler is coalesced to its newest tick, and every shot still arrives, in order."""
    make_app()
    bridge = EngineBridge(coalesce=(Tick,))
    got_ticks, got_shots, threads = [], [], set()
    gui_busy, burst_posted = threading.Event(), threading.Event()

    def on_tick(e):
        got_ticks.append(e.n)
        threads.add(QThread.currentThread())
        if e.n == 0:                    # hold the GUI thread while the engine posts a burst
            gui_busy.set()
            assert burst_posted.wait(5.0)

    bridge.on(Tick, on_tick)
    bridge.on(Shot, lambda e: (got_shots.append(e.n), threads.add(QThread.currentThread())))

    def engine():
        bridge.post(Tick(0))
        if not gui_busy.wait(5.0):      # the GUI loop is running and inside the first handler
            return
        for i in range(1, 500):
            bridge.post(Tick(i))
            if i % 100 == 0:
                bridge.post(Shot(i))
        burst_posted.set()

    t = threading.Thread(target=engine, name="fake-engine")
    t.start()
    qtbot.waitUntil(lambda: bool(got_ticks) and got_ticks[-1] == 499, timeout=5000)
    t.join(5.0)
    assert gui_busy.is_set() and burst_posted.is_set()   # the posts did interleave with the loop
    assert got_shots == [100, 200, 300, 400]             # every shot, in order
    assert got_ticks == [0, 499]                         # the burst of 499 ticks coalesced to its newest
    assert bridge.dropped_stale == 498
    assert threads == {QApplication.instance().thread()}


def test_handler_exception_becomes_a_message(qtbot):
    make_app()
    bridge = EngineBridge()
    messages = []
    bridge.error_handler = messages.append

    def bad(_):
        raise ValueError("broken frame")

    bridge.on(Shot, bad)
    bridge.post(Shot(1))
    qtbot.waitUntil(lambda: bool(messages), timeout=2000)
    assert messages == ["ValueError: broken frame"]
