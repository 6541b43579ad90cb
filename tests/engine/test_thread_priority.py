"""Background workers run nicer than the thread that made them (Linux, per thread), the
threads they start inherit it, and the GUI/tracking thread is untouched."""

import sys
import threading

import numpy as np
import pytest

from engine import thread_priority as tp
from engine.preview_worker import LatestWinsWorker, RenderRequest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice is Linux's")


@pytest.fixture(autouse=True)
def restore():
    yield
    tp.configure(0)


def test_a_background_thread_and_its_children_are_lowered_and_the_caller_is_not():
    base = tp.thread_nice()
    seen = {}

    def child():
        seen["child"] = tp.thread_nice()

    def worker():
        seen["applied"] = tp.background()
        seen["worker"] = tp.thread_nice()
        t = threading.Thread(target=child)
        t.start()
        t.join()

    tp.configure(3)
    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen == {"applied": 3, "worker": min(19, base + 3), "child": min(19, base + 3)}
    assert tp.thread_nice() == base                     # the calling (GUI) thread is as it was


def test_a_worker_started_by_a_background_worker_lands_at_the_same_level_not_lower():
    """The X-ray registration's worker is started by the (lowered) procedure thread: it runs
    at the background level, not ``nice`` below it again."""
    base = tp.thread_nice()
    tp.configure(4)
    seen = {}

    def inner():
        seen["applied"] = tp.background()
        seen["inner"] = tp.thread_nice()

    def outer():
        tp.background()
        t = threading.Thread(target=inner)
        t.start()
        t.join()

    t = threading.Thread(target=outer)
    t.start()
    t.join()
    assert seen == {"applied": min(19, base + 4) - base, "inner": min(19, base + 4)}


def test_nice_zero_changes_nothing():
    base = tp.thread_nice()
    tp.configure(0)
    out = []
    t = threading.Thread(target=lambda: out.append((tp.background(), tp.thread_nice())))
    t.start()
    t.join()
    assert out == [(0, base)]


def test_the_preview_render_worker_renders_at_the_lowered_priority():
    base = tp.thread_nice()
    tp.configure(4)
    seen, done = [], threading.Event()
    w = LatestWinsWorker(lambda T, still: (seen.append(tp.thread_nice()), np.zeros((2, 2)))[1],
                         lambda r: done.set())
    w.start()
    try:
        w.submit(RenderRequest(1, None, True, 0.0, 0.0))
        assert done.wait(5)
    finally:
        w.stop()
    assert seen == [min(19, base + 4)]
