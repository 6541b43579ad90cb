"""OpenIGTLink tracking client: TRANSFORM and TDATA from a tracker (PLUS, Slicer), on our clock.

We connect out to ``HOST:PORT`` (nothing listens); the bytes are read and checked by
``engine.igtl_wire`` (bounded reads, body limits by type — ``max_transform_body_bytes`` for
TRANSFORM, TDATA and other small types, ``max_body_bytes`` for the bulk types (IMAGE, ...)
a PLUS server may stream on the same connection —, CRC-64, header versions 1 and 2). This
module keeps the tracking logic: which devices are ours, what a message means, and the clock.

- **Messages**: TRANSFORM (one device) and TDATA (PLUS's tracking data: several tools in
  one message, each element named). Other types (STATUS, STRING, IMAGE, unknown names)
  are read past without being held (a 60 MB IMAGE costs a 64 KiB buffer) and counted as
  ``ignored``. A TRANSFORM whose v2 metadata says ``TransformStatus`` is not OK (PLUS:
  tool out of view) becomes a not-visible sample.
- **Devices**: with ``devices`` given (the configured markers), any other name is
  ignored, logged once, and listed in :attr:`unknown_devices`; PLUS streams
  every transform it knows (``ReferenceToTracker``, ``StylusTipToStylus``, ...).
- **One clock** (DESIGN.md "Time"): a sample's ``t`` is on ``clock`` (the console's
  monotonic clock). The header timestamps (the sender's clock, perhaps hours off) are
  mapped through a measured offset (:class:`engine.clock_sync.ClockOffset`, the running
  minimum of receive minus send), so the samples keep the tracker's acquisition spacing;
  a sender that sends no timestamps gets the arrival time. ``latency_s`` is the delay
  above the fastest message seen. :meth:`clock_status` says which, with offset and jitter.
- **Bad input** is counted and the client keeps running: an untrustworthy stream (garbage,
  oversize, truncation) is closed and reconnected; a bad CRC, a malformed content, NaN or a
  non-rigid matrix drops that message (counted for its device when known). Each rejection
  is also counted by kind in ``stats().extra`` (:data:`REJECT_KINDS`, keys
  ``rejected_<kind>``); poses of devices that are not ours count as ``ignored_device``.
  Only a message that yields a pose (or a tracker's not-visible report) of ours feeds the
  clock estimate: a malformed message's timestamp never moves our clock.

Reconnects back off exponentially (``reconnect_min_s`` doubling to ``reconnect_max_s``),
reset once a connection delivers a valid pose. Staleness is the watchdog's job
(``state.MarkerStates``). ``poll``/``start``/``stop`` from the owner thread; the reader
runs on "igtl-client".
"""

from __future__ import annotations

import dataclasses
import logging
import math
import socket
import threading
import time
from collections import deque
from typing import Callable, Iterable

from engine.clock_sync import ClockOffset, ClockSyncStatus
from engine.config import IgtlTracking
from engine.igtl_wire import (WIRE_KINDS, WireError, body_limit, client_loop, decode_tdata,
                              decode_transform, read_message, split_body)
from engine.tracking.source import PoseSample, TrackingSource

log = logging.getLogger(__name__)

TRACKING_TYPES = ("TRANSFORM", "TDATA")
# how a message can be refused: the framing's kinds, then the content's
REJECT_KINDS = WIRE_KINDS + ("malformed", "nan", "non_rigid")


class IgtlClient(TrackingSource):
    """Streams TRANSFORM / TDATA messages from an OpenIGTLink server into :class:`PoseSample`s.

    ``devices``: the device names to keep (None: all). ``clock``: the clock samples are put
    on (default ``time.monotonic``). ``clock_offset``: share an estimator with another
    connection to the same sender (IGTL IMAGE from the same PLUS server).
    """

    def __init__(self, host: str, port: int, settings: IgtlTracking | None = None,
                 rigid_tol: float = 1e-3, devices: Iterable[str] | None = None,
                 clock: Callable[[], float] = time.monotonic, clock_offset: ClockOffset | None = None):
        super().__init__(rigid_tol, name=f"igtl://{host}:{port}")
        self.host, self.port = host, int(port)
        self.settings = settings or IgtlTracking()
        self.devices = None if devices is None else frozenset(devices)
        self.clock = clock
        self.clock_offset = clock_offset or ClockOffset()
        self._unknown: set[str] = set()
        self._queue: deque[PoseSample] = deque()
        self._qlock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.connected = False

    # -- TrackingSource ---------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=client_loop, name="igtl-client", daemon=True,
                                        args=(self.host, self.port, self.settings, self._stop,
                                              self._session, self.name, self._on_event))
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    def poll(self) -> list[PoseSample]:
        with self._qlock:
            out = list(self._queue)
            self._queue.clear()
        return out

    def clock_status(self) -> ClockSyncStatus:
        return self.clock_offset.status()

    # -- reader thread ------------------------------------------------------------------
    def _on_event(self, what: str) -> None:
        self.connected = what == "connected"
        self._set_extra("connected", int(self.connected))
        if what in ("connected", "connect_failure"):
            self._set_extra("connects" if what == "connected" else "connect_failures", 1, add=True)

    def _limit(self, mtype: str) -> int:
        return body_limit(mtype, self.settings)

    def _count(self, kind: str) -> None:
        self._set_extra(f"rejected_{kind}" if kind in REJECT_KINDS else kind, 1, add=True)

    def _session(self, sock: socket.socket) -> bool:
        """Read messages until the peer closes, the stream breaks or we stop; True if a
        valid pose arrived (the reconnect back-off resets)."""
        got = False
        while not self._stop.is_set():
            try:
                msg = read_message(sock, self._stop, self._limit, self.settings.read_timeout_s,
                                   keep=lambda head: head.type in TRACKING_TYPES)
            except WireError as exc:
                self._count(exc.kind)
                if exc.resync:
                    self._reject(exc.reason)
                    return got
                self._reject(exc.reason, self._known(exc.device))
                continue
            if msg is None:
                return got
            head, body = msg
            if body is None:
                self._count("ignored")
                continue
            got = self._on_message(head, body, self.clock()) or got
        return got

    def _known(self, device: str | None) -> str | None:
        """``device`` if it is one of ours (None for unknown ones: counted, not tracked)."""
        if device is None or self.devices is None or device in self.devices:
            return device
        with self._qlock:
            new = device not in self._unknown
            self._unknown.add(device)
        if new:
            log.info("%s: ignoring device %r (not a configured marker)", self.name, device)
        return None

    @property
    def unknown_devices(self) -> tuple[str, ...]:
        """Device names that arrived but are not ours (each logged once)."""
        with self._qlock:
            return tuple(sorted(self._unknown))

    def _on_message(self, head, body, t_receive: float) -> bool:
        """Decode, validate and queue one TRANSFORM / TDATA; True if a valid pose of ours came."""
        try:
            content, meta = split_body(head, body)
            if head.type == "TDATA":
                tools = [(name, m) for name, _kind, m in decode_tdata(content)]
            else:
                tools = [(head.device, decode_transform(content))]
        except ValueError as exc:
            self._count("malformed")
            self._reject(f"malformed {head.type} ({exc})", self._known(head.device) if head.type ==
                         "TRANSFORM" else None)
            return False
        status = meta.get("TransformStatus", "OK").upper()
        out: list[PoseSample] = []
        for name, m in tools:
            if self._known(name) is None:
                self._count("ignored_device")
                continue
            if head.type == "TRANSFORM" and status != "OK":
                out.append(self._not_visible(name, 0.0, f"tracker reports {status}"))
                continue
            s = self._accept(name, m, 0.0)
            if s is None:
                self._count("nan" if not all(math.isfinite(x) for row in m for x in row) else "non_rigid")
            else:
                out.append(s)
        if not out:
            return False
        t, latency = self.clock_offset.map(head.timestamp, t_receive)
        for s in out:
            self._push(dataclasses.replace(s, t=float(t), latency_s=latency))
        return any(s.valid for s in out)

    def _push(self, s: PoseSample) -> None:
        with self._qlock:
            if len(self._queue) >= self.settings.queue_size:
                self._queue.popleft()
                self._count_overflow()
            self._queue.append(s)
