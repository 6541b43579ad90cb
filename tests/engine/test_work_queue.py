import queue
import threading

import pytest

from engine.work_queue import WorkQueue


def test_idle_only_once_every_item_put_is_done_and_the_end_marker_is_not_counted():
    w = WorkQueue()
    assert w.wait_until_idle(0.01)                     # nothing put: idle at once
    w.put("a")
    w.put("b")
    w.end()
    assert w.unfinished == 2
    assert not w.wait_until_idle(0.05)
    assert w.get(0.1) == "a"
    assert w.unfinished == 2                           # taken, not done yet
    w.done()
    assert not w.wait_until_idle(0.05)                 # "b" is still unfinished
    assert w.unfinished == 1
    assert w.get(0.1) == "b"
    w.done()
    assert w.wait_until_idle(0.01)
    assert w.get(0.1) is None                          # the stop marker, not work
    with pytest.raises(queue.Empty):
        w.get(0.01)


def test_a_waiter_wakes_when_the_worker_finishes():
    w = WorkQueue()
    w.put(1)
    woke = []
    t = threading.Thread(target=lambda: woke.append(w.wait_until_idle(5.0)))
    t.start()
    assert w.get(1.0) == 1
    w.done()
    t.join(5.0)
    assert woke == [True]
