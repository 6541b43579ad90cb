"""Background threads yield the CPU to the GUI and tracking threads (Linux nice, per thread).

On two cores the DRR render threads (numba's OpenMP team) can hold both cores while the GUI
thread waits for one; the console's longest GUI block then grows by a scheduler slice or two.
Linux keeps a nice value per thread and a thread starts with its creator's, so a worker that
lowers itself *before* its first parallel kernel also lowers the OpenMP team it creates.
``configure(nice)`` once per process (the stack does, from ``threads.background_nice``); every
heavy worker calls :func:`background` first thing in its thread. Elsewhere than Linux, or with
``nice`` 0, nothing changes. Raising priority would need privileges; lowering never does.
"""

from __future__ import annotations

import os
import sys
import threading

_nice = 0


def configure(nice: int) -> None:
    """How much lower (0-19) the background threads run than the thread that made them."""
    global _nice
    _nice = max(0, min(19, int(nice)))


def background() -> int:
    """Lower the calling thread by the configured amount; returns the amount applied (0: none)."""
    if _nice <= 0 or not sys.platform.startswith("linux") or not hasattr(os, "setpriority"):
        return 0
    tid = threading.get_native_id()
    try:
        now = os.getpriority(os.PRIO_PROCESS, tid)
        os.setpriority(os.PRIO_PROCESS, tid, min(19, now + _nice))
    except OSError:          # a sandbox that forbids it: the thread runs as before
        return 0
    return _nice


def thread_nice(tid: int | None = None) -> int:
    """The nice value of a thread (default: the calling one)."""
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id() if tid is None else tid)
