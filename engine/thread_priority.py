"""Background threads yield the CPU to the GUI and tracking threads (Linux nice, per thread).

On two cores the DRR render threads (numba's OpenMP team) can hold both cores while the GUI
thread waits for one; the console's longest GUI block then grows by a scheduler slice or two.
Linux keeps a nice value per thread and a thread starts with its creator's, so a worker that
lowers itself *before* its first parallel kernel also lowers the OpenMP team it creates.
``configure(nice)`` once per process (the stack does, from ``threads.background_nice``); every
heavy worker calls :func:`background` first thing in its thread. The level is absolute: the
configuring thread's nice plus ``nice``, so a worker started by another background worker (the
X-ray registration by the procedure thread) lands at the same level, not ``nice`` lower again.
Elsewhere than Linux, or with ``nice`` 0, nothing changes. Raising priority would need
privileges; lowering never does.
"""

from __future__ import annotations

import os
import sys
import threading

_nice = 0
_base = 0                    # the configuring (GUI) thread's nice


def _supported() -> bool:
    return sys.platform.startswith("linux") and hasattr(os, "setpriority")


def configure(nice: int) -> None:
    """How much lower (0-19) the background threads run than the calling (GUI) thread."""
    global _nice, _base
    _nice = max(0, min(19, int(nice)))
    _base = thread_nice() if _supported() else 0


def background() -> int:
    """Put the calling thread at the background level (the configuring thread's nice +
    ``nice``, at most 19); returns how much lower than that thread it now runs (0: none)."""
    if _nice <= 0 or not _supported():
        return 0
    tid = threading.get_native_id()
    target = min(19, _base + _nice)
    try:
        if os.getpriority(os.PRIO_PROCESS, tid) < target:
            os.setpriority(os.PRIO_PROCESS, tid, target)
    except OSError:          # a sandbox that forbids it: the thread runs as before
        return 0
    return target - _base


def thread_nice(tid: int | None = None) -> int:
    """The nice value of a thread (default: the calling one)."""
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id() if tid is None else tid)
