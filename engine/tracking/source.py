"""The tracking-source interface: pose samples, validation, per-marker counters.

Every source (simulated OR, OpenIGTLink client, replay) delivers :class:`PoseSample`s
through ``poll()``. A pose leaves a source only after :meth:`TrackingSource._accept` has
checked it (finite, rigid within ``rigid_tol``); a matrix that fails is counted as
*rejected* for its marker and dropped, with a logged reason (rate-limited, so a stream of
garbage cannot flood the log). A sample with ``valid=False`` is a tracker's own report
that the marker is not visible: it carries no pose and is counted as *invalid*.

``marker`` is the tracker's device name (``cfg.markers.*``, PLUS style ``CarmToTracker``).
Units: mm; ``t`` seconds on the console's clock (the ``clock`` the source was given:
DESIGN.md "Time" — a source with a clock of its own maps it, see ``engine.clock_sync``). Thread-safe: a source's
reader thread may count while any thread calls ``stats()``.
"""

from __future__ import annotations

import logging
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import numpy as np

from engine.geometry import RigidTransform, rigidity_error

log = logging.getLogger(__name__)

DEFAULT_RIGID_TOL = 1e-3
_LOG_EVERY_S = 5.0


@dataclass(frozen=True)
class PoseSample:
    """One tracker report: ``T`` is ``T_S_<marker>`` (None when not ``valid``).

    ``t``: acquisition time, seconds on the console's clock. ``latency_s``: how old the
    sample was when it arrived, where the source can tell (header timestamps), else None.
    """

    marker: str
    T: RigidTransform | None
    t: float
    valid: bool
    reason: str = ""
    latency_s: float | None = None


@dataclass
class MarkerCounts:
    """Per-marker counters: valid poses delivered, not-visible reports, malformed poses dropped."""

    received: int = 0
    invalid: int = 0
    rejected: int = 0


@dataclass(frozen=True)
class SourceStats:
    """A snapshot of a source's counters. ``rejected`` counts what could not be tied to a
    marker (garbage bytes, bad headers, bad CRC); ``extra`` holds source-specific numbers."""

    markers: Mapping[str, MarkerCounts]
    rejected: int = 0
    overflows: int = 0
    extra: Mapping[str, float] = field(default_factory=dict)


def check_pose(matrix, tol: float = DEFAULT_RIGID_TOL) -> tuple[RigidTransform | None, str]:
    """Validate a 4x4 from a tracker: ``(pose, "")`` or ``(None, reason)``.

    A matrix within ``tol`` of rigid (float32 transport is never exact) is projected onto
    SO(3) by SVD so what leaves a source is rigid to machine precision.
    """
    try:
        m = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        return None, "not numeric"
    if m.shape != (4, 4):
        return None, f"shape {m.shape}, not 4x4"
    if not np.all(np.isfinite(m)):
        return None, "NaN or infinity in matrix"
    err = rigidity_error(m)
    if err > tol:
        return None, f"not rigid (deviation {err:.2g} > {tol:.2g})"
    u, _, vt = np.linalg.svd(m[:3, :3])
    out = np.eye(4)
    out[:3, :3] = u @ vt
    out[:3, 3] = m[:3, 3]
    return RigidTransform(out), ""


class TrackingSource(ABC):
    """Base of all tracking sources. Construct, then ``start()``; ``stop()`` when done.

    ``poll()`` never blocks: it returns every sample since the previous poll, in arrival
    order. Subclasses call :meth:`_accept` / :meth:`_reject` so counting and logging are
    uniform. ``start``/``stop``/``poll`` are meant for one owner thread (the engine thread).
    """

    def __init__(self, rigid_tol: float = DEFAULT_RIGID_TOL, name: str = "source"):
        self.rigid_tol = rigid_tol
        self.name = name
        self._counts: dict[str, MarkerCounts] = {}
        self._rejected = 0
        self._overflows = 0
        self._extra: dict[str, float] = {}
        self._count_lock = threading.Lock()
        self._last_log: dict[tuple[str, str], tuple[float, int]] = {}

    @abstractmethod
    def start(self) -> None: ...

    @abstractmethod
    def stop(self) -> None: ...

    @abstractmethod
    def poll(self) -> list[PoseSample]: ...

    def clock_status(self):
        """How the source's own clock maps onto ours (``engine.clock_sync.ClockSyncStatus``);
        None for sources that stamp samples on our clock themselves."""
        return None

    @property
    def unknown_devices(self) -> tuple[str, ...]:
        """Device names the source saw but ignores (not configured markers)."""
        return ()

    def stats(self) -> SourceStats:
        with self._count_lock:
            markers = {k: MarkerCounts(v.received, v.invalid, v.rejected) for k, v in self._counts.items()}
            return SourceStats(MappingProxyType(markers), self._rejected, self._overflows,
                               MappingProxyType(dict(self._extra)))

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    # -- for subclasses -------------------------------------------------------------
    def _accept(self, marker: str, matrix, t: float, latency_s: float | None = None) -> PoseSample | None:
        """Validate a pose; returns the sample to deliver, or None (counted, logged)."""
        pose, why = check_pose(matrix, self.rigid_tol)
        with self._count_lock:
            c = self._counts.setdefault(marker, MarkerCounts())
            if pose is None:
                c.rejected += 1
            else:
                c.received += 1
        if pose is None:
            self._log_drop(marker, why)
            return None
        return PoseSample(marker, pose, float(t), True, "", latency_s)

    def _not_visible(self, marker: str, t: float, reason: str,
                     latency_s: float | None = None) -> PoseSample:
        """A tracker's report that ``marker`` is not visible now (counted as invalid)."""
        with self._count_lock:
            self._counts.setdefault(marker, MarkerCounts()).invalid += 1
        return PoseSample(marker, None, float(t), False, reason, latency_s)

    def _reject(self, reason: str, marker: str | None = None) -> None:
        """Count a malformed message (for ``marker`` when known) and log why."""
        with self._count_lock:
            if marker is None:
                self._rejected += 1
            else:
                self._counts.setdefault(marker, MarkerCounts()).rejected += 1
        self._log_drop(marker or "?", reason)

    def _count_overflow(self, n: int = 1) -> None:
        with self._count_lock:
            self._overflows += n

    def _set_extra(self, key: str, value: float, add: bool = False) -> None:
        with self._count_lock:
            self._extra[key] = self._extra.get(key, 0) + value if add else value

    def _log_drop(self, marker: str, reason: str) -> None:
        # First occurrence of each (marker, reason) at once, then a summary every few seconds.
        key = (marker, reason.split(" (")[0])
        now = time.monotonic()
        with self._count_lock:
            last, n = self._last_log.get(key, (-1e18, 0))
            if now - last >= _LOG_EVERY_S:
                self._last_log[key] = (now, 0)
                emit, count = True, n
            else:
                self._last_log[key] = (last, n + 1)
                emit, count = False, 0
        if emit:
            more = f" ({count} more since last report)" if count else ""
            log.warning("%s: dropped pose for %s: %s%s", self.name, marker, reason, more)
