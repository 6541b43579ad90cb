"""Record any tracking source to JSON lines, and replay a recording.

One line per sample, flushed as written (a crash loses at most the line being written)::

    {"rx": 12.345, "marker": "CarmToTracker", "t": 12.3, "valid": true,
     "T": [[...4x4...]], "reason": "", "latency_s": 0.02}

``rx`` is the arrival time on the recorder's clock; ``t`` the sample's own time. Floats are
written with ``repr`` (json's default), which round-trips exactly, so a replay is
bit-identical to what was recorded. The first line is a header ``{"format":
"xguidear-track/1", ...}``. Replay at 1× follows the injectable clock (sample i is released
once ``clock() - start >= rx_i - rx_0``) or, with ``speed=None``, as fast as polled.
Replayed samples are put on the replay's clock (DESIGN.md "Time": one clock): ``t`` is
shifted by ``start - rx_0`` (and its spacing divided by ``speed``), poses stay bit-identical.
Owner thread only (like every source's ``poll``).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Callable

import numpy as np

from engine.tracking.source import PoseSample, TrackingSource

FORMAT = "xguidear-track/1"


class ReplayError(ValueError):
    """A recording that cannot be replayed: ``path``, ``line`` (1-based) and why."""

    def __init__(self, path, line: int, reason: str):
        self.path, self.line, self.reason = str(path), line, reason
        super().__init__(f"{path}: line {line}: {reason}" if line else f"{path}: {reason}")


def sample_to_json(s: PoseSample, rx: float) -> str:
    return json.dumps({"rx": rx, "marker": s.marker, "t": s.t, "valid": s.valid,
                       "T": s.T.matrix.tolist() if s.T is not None else None,
                       "reason": s.reason, "latency_s": s.latency_s}, allow_nan=False)


class RecordingSource(TrackingSource):
    """Wraps ``inner``: every polled sample is passed through and appended to ``path``."""

    def __init__(self, inner: TrackingSource, path, clock: Callable[[], float] = time.monotonic):
        super().__init__(inner.rigid_tol, name=f"record({inner.name})")
        self.inner, self.path, self.clock = inner, Path(path), clock
        self._file = None

    def start(self) -> None:
        self._file = open(self.path, "w", encoding="utf-8")
        self._file.write(json.dumps({"format": FORMAT, "source": self.inner.name}) + "\n")
        self._file.flush()
        self.inner.start()

    def stop(self) -> None:
        self.inner.stop()
        if self._file is not None:
            self._file.close()
            self._file = None

    def poll(self) -> list[PoseSample]:
        samples = self.inner.poll()
        if samples and self._file is not None:
            rx = self.clock()
            for s in samples:
                self._file.write(sample_to_json(s, rx) + "\n")
            self._file.flush()
        return samples

    def stats(self):
        return self.inner.stats()

    def clock_status(self):
        return self.inner.clock_status()

    @property
    def unknown_devices(self) -> tuple[str, ...]:
        return self.inner.unknown_devices


def read_recording(path) -> list[tuple[float, PoseSample]]:
    """Parse a recording into ``(rx, sample)`` pairs; raises ReplayError on a bad line.
    A truncated last line (a crash mid-write) is ignored."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ReplayError(p, 0, f"cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    if not lines:
        raise ReplayError(p, 1, "empty file")
    try:
        head = json.loads(lines[0])
    except json.JSONDecodeError:
        head = None
    if not isinstance(head, dict) or head.get("format") != FORMAT:
        raise ReplayError(p, 1, f"not a tracking recording (expected format {FORMAT!r})")
    out = []
    for i, line in enumerate(lines[1:], start=2):
        try:
            d = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines):
                break
            raise ReplayError(p, i, "not JSON") from None
        try:
            out.append((float(d["rx"]), _sample(d)))
        except (KeyError, TypeError, ValueError) as exc:
            raise ReplayError(p, i, f"bad sample ({exc})") from None
    return out


def _sample(d: dict) -> PoseSample:
    from engine.geometry import RigidTransform

    T = d["T"]
    if d["valid"]:
        m = np.array(T, dtype=np.float64)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise ValueError("T must be a finite 4x4")
        T = RigidTransform(m)
    else:
        T = None
    lat = d.get("latency_s")
    t = float(d["t"])
    if not math.isfinite(t):
        raise ValueError("t must be finite")
    return PoseSample(str(d["marker"]), T, t, bool(d["valid"]), str(d.get("reason", "")),
                      None if lat is None else float(lat))


class ReplaySource(TrackingSource):
    """Plays a recording back: at ``speed`` × real time on ``clock``, or all at once
    (``speed=None``; ``max_batch`` caps one poll). Poses are re-validated like any source's."""

    def __init__(self, path, clock: Callable[[], float] = time.monotonic, speed: float | None = 1.0,
                 max_batch: int | None = None, rigid_tol: float = 1e-3):
        super().__init__(rigid_tol, name=f"replay:{path}")
        if speed is not None and not speed > 0:
            raise ValueError(f"speed must be > 0 or None, got {speed}")
        self.path, self.clock, self.speed, self.max_batch = Path(path), clock, speed, max_batch
        self._items = read_recording(self.path)
        self._i = 0
        self._start: float | None = None

    @property
    def shift_s(self) -> float | None:
        """Replay clock minus recording clock (the first arrival maps to ``start()``)."""
        return None if self._start is None else self._start - self._items[0][0]

    @property
    def finished(self) -> bool:
        return self._i >= len(self._items)

    def start(self) -> None:
        self._start = self.clock()
        self._i = 0

    def stop(self) -> None:
        self._start = None

    def poll(self) -> list[PoseSample]:
        if self._start is None or self.finished:
            return []
        if self.speed is None:
            end = len(self._items) if self.max_batch is None else min(len(self._items), self._i + self.max_batch)
        else:
            elapsed = (self.clock() - self._start) * self.speed
            rx0 = self._items[0][0]
            end = self._i
            while end < len(self._items) and self._items[end][0] - rx0 <= elapsed:
                end += 1
        out = []
        rx0, scale = self._items[0][0], 1.0 / (self.speed or 1.0)
        for _, s in self._items[self._i:end]:
            t = self._start + (s.t - rx0) * scale
            if not s.valid:
                out.append(self._not_visible(s.marker, t, s.reason, s.latency_s))
            elif (a := self._accept(s.marker, s.T.matrix, t, s.latency_s)) is not None:
                # keep the recorded matrix itself: bit-identical, not re-orthonormalised
                out.append(PoseSample(a.marker, s.T, a.t, True, "", a.latency_s))
        self._i = end
        return out
