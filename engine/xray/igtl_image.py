"""OpenIGTLink IMAGE source: X-rays streamed by a C-arm bridge or PLUS, as XRayImages.

We connect out to ``xray.igtl.server`` (nothing listens) with the shared framing of
``engine.igtl_wire``: bounded reads that hold only what arrived, the body size limited to
``tracking.igtl.max_body_bytes`` for IMAGE and the other bulk types, to
``max_transform_body_bytes`` for the rest, CRC-64 checked, header v1 and v2. Other message
types, and IMAGEs of other devices, are read past without being held (``skipped``); IMAGE
messages from ``xray.igtl.device`` (any, if empty) are
unpacked with pyigtl and must hold one 2D single-component frame (a (1, H, W) volume or
pyigtl's 2D layout); uint16 stays uint16, other scalar types become float32.
A bad message is counted and dropped; a stream that cannot be trusted (garbage header,
oversize body, truncation) is closed and reconnected, backing off as ``tracking.igtl`` says.
``reject_kinds`` counts the rejections by kind (the wire's kinds, then ``malformed``).

Orientation: IGTL's i axis is the image's columns, j its rows; then ``image_to_detector``.
Pixel spacing (the ijk-to-world column norms; exactly 1 mm is taken as "not given", pyigtl's
default) is checked like DICOM's (``xray.geometry_tolerance``).
``t_exposure``: the header timestamp mapped onto our ``clock`` through a measured offset
(``engine.clock_sync``: the sender's clock may be hours off); the stack hands in the
tracking client's estimator when both connect to the same host (one PLUS server, one
clock), else this source measures its own. A message without a timestamp: its arrival.
Threads: the reader runs on "xray-igtl"; ``poll``/``start``/``stop`` from the owner.
"""

from __future__ import annotations

import struct
import threading
import time
from typing import Callable

import numpy as np

from engine.clock_sync import ClockOffset
from engine.config import Config
from engine.igtl_wire import WIRE_KINDS, WireError, body_limit, client_loop, read_message
from engine.xray.source import XRayImage, XRayImportError, XRaySource, geometry_warnings, into_detector


def decode_image(header_fields: dict, body: bytes) -> tuple[np.ndarray, dict]:
    """(H x W image, meta) from an IMAGE message body (CRC already checked). Raises
    XRayImportError for anything that is not one greyscale 2D frame."""
    import pyigtl

    dev = header_fields["device_name"]
    msg = pyigtl.ImageMessage()
    try:
        msg.unpack(header_fields, body)
    except (struct.error, ValueError, KeyError, IndexError, TypeError, NotImplementedError) as exc:
        raise XRayImportError(f"IMAGE {dev}", f"malformed IMAGE ({type(exc).__name__})") from None
    a = np.asarray(msg.image)
    if a.ndim != 3:
        raise XRayImportError(f"IMAGE {dev}", f"{a.shape[-1] if a.ndim == 4 else '?'}-component "
                              "image: only greyscale frames are X-rays")
    a = a.squeeze()
    if a.ndim != 2 or min(a.shape) < 2:
        raise XRayImportError(f"IMAGE {dev}", f"image of size {msg.image.shape[::-1]} (i, j, k) is not one 2D frame")
    a = a.astype(np.uint16 if a.dtype == np.uint16 else np.float32)    # also to native byte order
    if a.dtype == np.float32 and not np.all(np.isfinite(a)):
        raise XRayImportError(f"IMAGE {dev}", "pixel values are not finite")
    m = np.asarray(msg.ijk_to_world_matrix, dtype=np.float64)
    spacing = [float(np.linalg.norm(m[:3, 0])), float(np.linalg.norm(m[:3, 1]))]
    meta = {"device": dev, "pixel_spacing_mm": spacing, "metadata": dict(msg.metadata)}
    return a, meta


class IgtlImageSource(XRaySource):
    """IMAGE messages from an OpenIGTLink server, one XRayImage each."""

    def __init__(self, host: str, port: int, cfg: Config, device: str | None = None,
                 clock: Callable[[], float] = time.monotonic, clock_offset: ClockOffset | None = None):
        super().__init__(f"igtl-image://{host}:{port}")
        self.host, self.port = host, int(port)
        self.cfg = cfg
        self.limits = cfg.tracking.igtl
        self.device = cfg.xray.igtl.device if device is None else device
        self.clock = clock
        self.clock_offset = clock_offset or ClockOffset()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.connected = False
        self.skipped = 0
        self.reject_kinds = dict.fromkeys(WIRE_KINDS + ("malformed",), 0)   # reader thread writes

    @classmethod
    def from_config(cls, cfg: Config, **kw) -> "IgtlImageSource":
        host, _, port = cfg.xray.igtl.server.removeprefix("igtl://").rpartition(":")
        return cls(host.strip("[]"), int(port), cfg, **kw)

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=client_loop, name="xray-igtl", daemon=True,
                                        args=(self.host, self.port, self.limits, self._stop,
                                              self._session, self.name, self._on_event))
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    # -- reader thread -------------------------------------------------------------------
    def _on_event(self, what: str) -> None:
        self.connected = what == "connected"

    def _limit(self, mtype: str) -> int:
        return body_limit(mtype, self.limits)

    def _wanted(self, head) -> bool:
        return head.type == "IMAGE" and (not self.device or head.device == self.device)

    def _session(self, sock) -> bool:
        got = False
        while not self._stop.is_set():
            try:
                msg = read_message(sock, self._stop, self._limit, self.limits.read_timeout_s,
                                   keep=self._wanted)
            except WireError as exc:
                self.reject_kinds[exc.kind] += 1
                self._reject(exc.reason, f"message from {exc.device or '?'}")
                if exc.resync:
                    return got
                continue
            if msg is None:
                return got
            head, body = msg
            if body is None:
                self.skipped += 1
                continue
            got = self._on_image(head, body) or got
        return got

    def _on_image(self, head, body: bytes) -> bool:
        fields = {"header_version": head.version, "message_type": head.type,
                  "device_name": head.device, "timestamp": head.timestamp or 0.0}
        try:
            arr, meta = decode_image(fields, body)
        except XRayImportError as exc:
            self.reject_kinds["malformed"] += 1
            self._reject(exc.reason, f"IMAGE from {head.device}")
            return False
        spacing = meta["pixel_spacing_mm"]
        spacing = None if np.allclose(spacing, 1.0) else spacing     # pyigtl's default: not given
        meta["warnings"] = geometry_warnings(self.cfg.carm, None, spacing,
                                             arr.shape[1], self.cfg.xray.geometry_tolerance)
        t, _ = self.clock_offset.map(head.timestamp, self.clock())
        img, K, _ = into_detector(arr, self.cfg.xray.image_to_detector, self.cfg.carm)
        self._deliver(XRayImage(img, K, float(t), self.cfg.xray.exposure_s, "igtl", meta))
        return True
