"""Marker watchdog and pose history: ok / stale / lost, and the shot-pose rule.

States (per marker): ``ok`` (a valid pose arrived within ``stale_after_s``), ``stale``
(the last valid pose is older than that: SlicerIGT's 0.5 s watchdog), ``lost`` (never
seen, or the tracker's latest report says not visible). :class:`MarkerStatus` carries the
live pose only when ``ok``: an old pose is never shown as live (``last_T`` keeps it for a
greyed-out display).

The history ring buffer serves DESIGN.md "Time": :meth:`MarkerStates.pose_at_exposure`
takes the median of the last 200 ms before an exposure and flags motion or staleness.

Times: arrival ages use the injectable ``clock`` (default ``time.monotonic``); history is
keyed by the samples' own ``t`` — acquisition times on the same console clock (sources
map their own clocks onto it, DESIGN.md "Time"), which is what an exposure time is in.
Thread-safe: one thread (the engine's) updates; reads change nothing, any thread may read.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Iterable, Literal

import numpy as np

from engine.geometry import RigidTransform, median_pose, rotation_angles_deg
from engine.tracking.source import PoseSample

State = Literal["ok", "stale", "lost"]
MOVED_MM = 0.5
MOVED_DEG = 0.2


@dataclass(frozen=True)
class MarkerStatus:
    """One marker's watchdog verdict at ``clock()`` time ``now``.

    ``T`` is the live pose (``T_S_<marker>``) only when ``state == "ok"``; ``last_T`` is the
    last valid pose ever seen (or None); ``age_s`` its age on the arrival clock (inf if none).
    """

    marker: str
    state: State
    T: RigidTransform | None
    last_T: RigidTransform | None
    t_sample: float | None
    age_s: float
    reason: str
    stale_periods: int
    lost_periods: int


@dataclass(frozen=True)
class ShotPose:
    """A marker's pose for an exposure: median over the window, with the rule's flags.

    ``T`` is None only when the marker has no valid pose at all before the window's end.
    ``motion_mm``/``motion_deg``: the largest motion seen within the window.
    """

    T: RigidTransform | None
    moved: bool
    stale: bool
    n_samples: int
    motion_mm: float
    motion_deg: float

    @property
    def flags(self) -> frozenset[str]:
        return frozenset(n for n, on in (("moved", self.moved), ("stale", self.stale)) if on)

    def __iter__(self):
        """``T, flags = pose_at_exposure(...)`` works too."""
        return iter((self.T, self.flags))


class _Track:
    __slots__ = ("history", "last_valid", "last_arrival", "last_sample", "stale_periods",
                 "lost_periods", "latencies")

    def __init__(self, maxlen: int):
        self.history: deque[tuple[float, RigidTransform | None]] = deque(maxlen=maxlen)
        self.last_valid: PoseSample | None = None
        self.last_arrival = None
        self.last_sample: PoseSample | None = None
        self.stale_periods = 0          # gaps that have closed
        self.lost_periods = 0
        self.latencies: deque[float] = deque(maxlen=1024)


class MarkerStates:
    """Per-marker watchdog and pose history (``history_len`` samples per marker)."""

    def __init__(self, markers: Iterable[str] = (), stale_after_s: float = 0.5,
                 clock: Callable[[], float] = time.monotonic, history_len: int = 4096):
        self.stale_after_s = float(stale_after_s)
        self.clock = clock
        self._maxlen = int(history_len)
        self._lock = threading.Lock()
        self._tracks: dict[str, _Track] = {m: _Track(self._maxlen) for m in markers}

    @property
    def markers(self) -> tuple[str, ...]:
        with self._lock:
            return tuple(self._tracks)

    def update(self, samples: Iterable[PoseSample]) -> None:
        """Take samples from a source's ``poll()`` (arrival time = ``clock()`` now).
        The only method that changes state: reads (``status``, ``snapshot``,
        ``pose_at_exposure``) never do, so any thread may read."""
        now = self.clock()
        with self._lock:
            for s in samples:
                tr = self._tracks.get(s.marker)
                if tr is None:
                    tr = self._tracks[s.marker] = _Track(self._maxlen)
                if s.valid and s.T is not None:
                    if (tr.last_arrival is not None and tr.last_sample is not None and tr.last_sample.valid
                            and now - tr.last_arrival > self.stale_after_s):
                        tr.stale_periods += 1          # a gap that has just closed
                    tr.last_valid = s
                    tr.last_arrival = now
                    tr.history.append((s.t, s.T))
                    if s.latency_s is not None:
                        tr.latencies.append(s.latency_s)
                else:
                    if tr.last_sample is None or tr.last_sample.valid:
                        tr.lost_periods += 1
                    tr.history.append((s.t, None))
                tr.last_sample = s

    def status(self, marker: str) -> MarkerStatus:
        now = self.clock()
        with self._lock:
            tr = self._tracks.get(marker)
            if tr is None:
                return MarkerStatus(marker, "lost", None, None, None, float("inf"), "never seen", 0, 0)
            return self._status(marker, tr, now)

    def snapshot(self) -> dict[str, MarkerStatus]:
        """Every known marker's status, evaluated at one ``clock()`` instant."""
        now = self.clock()
        with self._lock:
            return {m: self._status(m, tr, now) for m, tr in self._tracks.items()}

    def _status(self, marker: str, tr: _Track, now: float) -> MarkerStatus:
        lv = tr.last_valid
        age = float("inf") if tr.last_arrival is None else now - tr.last_arrival
        last_T = lv.T if lv is not None else None
        t_sample = lv.t if lv is not None else None
        if tr.last_sample is None:
            state, reason = "lost", "never seen"
        elif not tr.last_sample.valid:
            state, reason = "lost", tr.last_sample.reason or "not visible"
        elif age > self.stale_after_s:
            state, reason = "stale", f"no update for {age:.2f} s"
        else:
            state, reason = "ok", ""
        periods = tr.stale_periods + (state == "stale")      # the gap going on counts already
        return MarkerStatus(marker, state, last_T if state == "ok" else None, last_T, t_sample,
                            age, reason, periods, tr.lost_periods)

    def latency_p95_s(self, marker: str) -> float | None:
        """95th percentile of the sources' reported latencies over the last samples (None
        when the source reports none)."""
        with self._lock:
            tr = self._tracks.get(marker)
            lat = list(tr.latencies) if tr is not None else []
        return float(np.percentile(lat, 95)) if lat else None

    def pose_at_exposure(self, marker: str, t_exposure: float, window_s: float = 0.2,
                         latency_s: float = 0.0) -> ShotPose:
        """Median pose over ``[t_exposure - latency_s - window_s, t_exposure - latency_s]``
        (source-clock seconds), flagged ``moved`` (> 0.5 mm / 0.2° within the window) or
        ``stale`` (no valid sample in the window, a not-visible report in it, or a gap
        longer than half the window). Call once samples up to the window's end have arrived.
        """
        t1 = t_exposure - latency_s
        t0 = t1 - window_s
        inside, before = [], None
        with self._lock:
            tr = self._tracks.get(marker)
            # newest first; samples may arrive slightly out of order, so look 1 s further back
            for t, T in reversed(tr.history) if tr is not None else ():
                if t < t0 - 1.0:
                    break
                if t0 <= t <= t1:
                    inside.append((t, T))
                elif t < t0 and before is None and T is not None:
                    before = T
            if before is None and tr is not None and all(T is None for _, T in inside):
                before = next((T for t, T in reversed(tr.history) if t <= t1 and T is not None), None)
        inside.sort(key=lambda x: x[0])
        poses = [T for _, T in inside if T is not None]
        invalid = len(poses) != len(inside)
        if not poses:
            return ShotPose(before, False, True, 0, 0.0, 0.0)
        times = [t for t, T in inside if T is not None]
        edges = [times[0] - t0] + [b - a for a, b in zip(times, times[1:])] + [t1 - times[-1]]
        stale = invalid or max(edges) > window_s / 2
        Rs = np.stack([T.R for T in poses])
        ts = np.stack([T.t for T in poses])
        R, t = median_pose(Rs, ts)
        mm, deg = _motion(Rs, ts, R, t)
        return ShotPose(RigidTransform.from_rt(R, t), mm > MOVED_MM or deg > MOVED_DEG, stale,
                        len(poses), mm, deg)


def _motion(Rs, ts, R, t) -> tuple[float, float]:
    """Largest motion in a window: start-vs-end (medians of the first and last quarter,
    which tracker noise barely moves, scaled up to the whole window as for a steady
    motion) and any single sample's departure from the median."""
    n = len(Rs)
    k = max(1, n // 4)
    (Ra, ta), (Rb, tb) = median_pose(Rs[:k], ts[:k]), median_pose(Rs[-k:], ts[-k:])
    scale = (n - 1) / (n - k) if n > k else 1.0
    mm = max(float(np.linalg.norm(tb - ta)) * scale, float(np.linalg.norm(ts - t, axis=1).max()))
    deg = max(float(rotation_angles_deg(Ra, Rb[None])[0]) * scale,
              float(rotation_angles_deg(R, Rs).max()))
    return mm, deg
