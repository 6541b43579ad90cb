"""A sender's clock mapped onto ours by a measured offset (DESIGN.md, "Time": one clock).

An OpenIGTLink tracker (PLUS, Slicer) stamps each message with its own clock: Unix time
on another PC that may be hours off, or PLUS's own system time. We never compare those
times with ours. For each message we know ``d = t_receive - t_send`` (our clock minus
theirs) = the true clock offset + the transport delay, and the delay is never negative, so
the **running minimum of d** over a sliding window is the offset plus the smallest delay
seen — robust to jitter (a late message only raises d) and to any constant difference
between the clocks. ``t_ours = t_send + offset`` then keeps the sender's own spacing
between samples (its acquisition times, not our arrival times) on our clock.

- The window (``window_s``) lets the offset follow a slow drift between the two clocks.
- A step of the sender's clock (NTP, a restart) shows as every new ``d`` far above the
  minimum; after ``step_samples`` such samples in a row the estimate restarts.
- ``jitter_s``: the 95th percentile of ``d - offset`` over the last samples (how much later
  than the fastest message a message typically arrives); ``latency_s`` of a sample is its
  own ``d - offset`` (the delay above the fastest seen: the true delay is unknowable
  without a common clock).

Thread-safe (one lock): the reader thread maps, any thread reads :meth:`status`.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ClockSyncStatus:
    """How a sender's clock maps onto ours: ``t_ours = t_sender + offset_s``.

    ``mode``: "sender" (its timestamps, mapped), "receive" (it sends none: arrival times
    used) or "none" (nothing arrived yet). ``jitter_s``: p95 of the delay above the
    fastest message (None before any). ``steps``: clock steps detected (restarts).
    """

    mode: str
    offset_s: float | None
    jitter_s: float | None
    samples: int
    steps: int

    def as_dict(self) -> dict:
        r = lambda x, k=6: None if x is None else round(float(x), k)   # noqa: E731
        return {"timestamps": self.mode, "offset_s": r(self.offset_s),
                "jitter_ms": r(None if self.jitter_s is None else self.jitter_s * 1e3, 3),
                "samples": self.samples, "clock_steps": self.steps}


class ClockOffset:
    """Sliding-window minimum of ``t_receive - t_send`` (see the module docstring)."""

    def __init__(self, window_s: float = 30.0, step_s: float = 1.0, step_samples: int = 20,
                 jitter_samples: int = 512):
        if not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s}")
        self.window_s, self.step_s, self.step_samples = float(window_s), float(step_s), int(step_samples)
        self._lock = threading.Lock()
        self._mins: deque[tuple[float, float]] = deque()   # (t_receive, d), d increasing
        self._excess: deque[float] = deque(maxlen=int(jitter_samples))
        self._above = 0
        self._n = 0
        self._n_receive = 0
        self._steps = 0

    def map(self, t_send: float | None, t_receive: float) -> tuple[float, float | None]:
        """``(t on our clock, delay above the fastest message)`` for one message. A message
        without a timestamp (``t_send`` None) gets its arrival time and no latency."""
        if t_send is None:
            with self._lock:
                self._n_receive += 1
            return float(t_receive), None
        d = float(t_receive) - float(t_send)
        with self._lock:
            self._n += 1
            if self._mins and d - self._mins[0][1] > self.step_s:
                self._above += 1
                if self._above >= self.step_samples:          # the sender's clock stepped
                    self._mins.clear()
                    self._excess.clear()
                    self._steps += 1
                    self._above = 0
            else:
                self._above = 0
            while self._mins and self._mins[-1][1] >= d:
                self._mins.pop()
            self._mins.append((float(t_receive), d))
            while self._mins[0][0] < t_receive - self.window_s:
                self._mins.popleft()
            offset = self._mins[0][1]
            excess = d - offset
            self._excess.append(excess)
        return float(t_send) + offset, excess

    @property
    def offset_s(self) -> float | None:
        with self._lock:
            return self._mins[0][1] if self._mins else None

    def status(self) -> ClockSyncStatus:
        with self._lock:
            if self._mins:
                jit = float(np.percentile(np.asarray(self._excess), 95)) if self._excess else 0.0
                return ClockSyncStatus("sender", self._mins[0][1], jit, self._n, self._steps)
            mode = "receive" if self._n_receive else "none"
            return ClockSyncStatus(mode, None, None, self._n_receive, self._steps)
