"""OpenIGTLink framing, the one implementation: header, bounded reads, CRC, v2 bodies, contents.

Used by the tracking client (``engine.tracking.igtl_client``: TRANSFORM, TDATA) and the
X-ray IMAGE source (``engine.xray.igtl_image``); nothing else parses OpenIGTLink bytes.

Wire format: a 58-byte big-endian header (version, type, device name, timestamp as 32.32
fixed point seconds, body size, CRC-64 ECMA-182 of the body — polynomial
0x42F0E1EBA9EA3693, as in OpenIGTLink's ``igtl_util.c``; pyigtl's ``CRC64``), then the body.
Header versions 1 and 2 are accepted (protocol version 3 still sends header version 2); a
version-2 body carries a 12-byte extended header, the content, then metadata.
Bounded: a body may not exceed the caller's limit for its type (:func:`body_limit`),
checked before a byte of it is read, and nothing is allocated for what a header merely
claims: a body grows with what arrives, read in chunks of at most ``CHUNK`` bytes, so a
reader holds at most what actually arrived plus one chunk. A message the caller does not
want (``keep``: its type or device) is read through a fixed buffer and dropped, unchecked.

Limits by type: the bulk types a PLUS server may send on the same connection as its
transforms (IMAGE, VIDEO, NDARRAY, POLYDATA, ... :data:`BULK_TYPES`) up to
``max_body_bytes``; every other type (TRANSFORM, TDATA, STATUS, STRING, unknown names) up
to ``max_transform_body_bytes`` (64 KiB), so a small-message type claiming megabytes is
garbage (resync) instead of megabytes read.

Errors: :class:`WireError` with ``resync=True`` means the stream cannot be trusted past
this point (garbage header, oversize body, truncation): close and reconnect — OpenIGTLink
has no sync marker. ``resync=False`` (a bad CRC) means the message was consumed whole and
may be dropped while the stream goes on. ``kind`` names the rejection for counters
(:data:`WIRE_KINDS`). Content decoders raise ``ValueError``.
Any thread; each socket read by one thread.
"""

from __future__ import annotations

import logging
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import Callable

from pyigtl.messages import CRC64

from engine.config import IgtlTracking

log = logging.getLogger(__name__)

HEADER = struct.Struct(">H12s20sIIQQ")      # 58 bytes
EXT_HEADER = struct.Struct(">HHII")         # v2 extended header, 12 bytes
TRANSFORM = struct.Struct(">12f")           # R11 R21 R31 R12 R22 R32 R13 R23 R33 TX TY TZ
TDATA_ELEMENT = struct.Struct(">20sBB12f")  # name, type, reserved, the TRANSFORM's 12 floats: 70 bytes
HEADER_VERSIONS = (1, 2)
TDATA_TYPES = {1: "tracker", 2: "6d", 3: "3d", 4: "5d"}
CHUNK = 64 * 1024                           # the most one recv may add beyond what arrived
# types whose bodies are legitimately large (OpenIGTLink v2/v3 type names)
BULK_TYPES = frozenset({"IMAGE", "VIDEO", "NDARRAY", "POLYDATA", "IMGMETA", "LBMETA", "COLORT",
                        "VIDEOMETA", "TRAJ", "POINT"})
WIRE_KINDS = ("bad_header", "oversize", "truncated", "bad_crc")

__all__ = ["BULK_TYPES", "CHUNK", "EXT_HEADER", "HEADER", "HEADER_VERSIONS", "Header", "TRANSFORM",
           "WIRE_KINDS", "WireError", "body_limit", "client_loop", "decode_tdata", "decode_transform",
           "discard_exact", "parse_header", "parse_metadata", "read_message", "recv_exact", "split_body"]


class WireError(Exception):
    """A framing problem: ``reason``; ``resync`` (reconnect) or not; ``device`` when known;
    ``kind`` one of :data:`WIRE_KINDS`."""

    def __init__(self, reason: str, resync: bool, device: str | None = None, kind: str = "bad_header"):
        super().__init__(reason)
        self.reason, self.resync, self.device, self.kind = reason, resync, device, kind


def body_limit(mtype: str, settings: IgtlTracking) -> int:
    """The largest body accepted for a message of type ``mtype`` (see the module doc)."""
    return settings.max_body_bytes if mtype in BULK_TYPES else settings.max_transform_body_bytes


@dataclass(frozen=True)
class Header:
    """A checked message header. ``timestamp``: sender's clock (s) or None if unset (0)."""

    version: int
    type: str
    device: str
    timestamp: float | None
    body_size: int
    crc: int


def ascii_name(raw: bytes) -> str | None:
    """A NUL-padded ASCII name field, or None if it holds anything but printable ASCII."""
    s = raw.rstrip(b"\0")
    if b"\0" in s or any(c < 0x20 or c > 0x7E for c in s):
        return None
    return s.decode("ascii")


def parse_header(raw: bytes, limit_for: Callable[[str], int]) -> Header:
    """Validate a 58-byte header (version, ASCII names, body size within ``limit_for(type)``)."""
    version, mtype, dev, sec, frac, size, crc = HEADER.unpack(raw)
    mtype_s, device = ascii_name(mtype), ascii_name(dev)
    if version not in HEADER_VERSIONS or not mtype_s or device is None:
        raise WireError("bad header (garbage bytes?)", resync=True)
    limit = limit_for(mtype_s)
    if size > limit:
        raise WireError(f"body over the limit ({size} bytes declared, limit {limit} for {mtype_s})", True, device,
                        kind="oversize")
    ts = sec + frac / 4294967296.0 if (sec or frac) else None
    return Header(version, mtype_s, device, ts, size, crc)


def recv_exact(sock: socket.socket, n: int, stop: threading.Event, read_timeout_s: float,
               idle_ok: bool) -> bytes | bytearray | None:
    """Exactly ``n`` bytes; None on stop or a clean close before any byte when ``idle_ok``.

    Holds only what arrived: each recv asks for at most :data:`CHUNK` bytes. The socket
    must have a short timeout (e.g. 0.1 s) so ``stop`` is seen. Waiting idle for a header
    is unbounded; once a message has begun, ``read_timeout_s`` without progress or a close
    is truncation (WireError, resync)."""
    buf = bytearray()
    last = time.monotonic()
    while len(buf) < n:
        chunk = _recv_some(sock, min(n - len(buf), CHUNK), stop, read_timeout_s, last,
                           started=bool(buf) or not idle_ok)
        if chunk is None:
            return None
        if not buf and len(chunk) == n:
            return chunk                        # the usual case: one recv, no copy
        buf += chunk
        last = time.monotonic()
    return buf


def discard_exact(sock: socket.socket, n: int, stop: threading.Event, read_timeout_s: float) -> bool:
    """Read and drop ``n`` bytes through a fixed :data:`CHUNK` buffer (a body we do not
    want, never held). False on stop; WireError (truncated, resync) as :func:`recv_exact`."""
    scratch = bytearray(min(n, CHUNK))
    view = memoryview(scratch)
    left = n
    last = time.monotonic()
    while left > 0:
        if stop.is_set():
            return False
        try:
            got = sock.recv_into(view[:min(left, CHUNK)])
        except socket.timeout:
            if time.monotonic() - last > read_timeout_s:
                raise WireError("truncated message (stalled)", resync=True, kind="truncated") from None
            continue
        except OSError as exc:             # reset by the peer
            if stop.is_set():
                return False
            raise WireError(f"truncated message ({exc.strerror or 'connection reset'})", resync=True,
                            kind="truncated") from None
        if got == 0:
            raise WireError("truncated message (connection closed)", resync=True, kind="truncated")
        left -= got
        last = time.monotonic()
    return True


def _recv_some(sock, want: int, stop, read_timeout_s: float, last: float, started: bool):
    """One non-empty recv of at most ``want`` bytes; None on stop, or a close or reset before
    the message started; WireError (truncated) on a stall, close or reset after."""
    while True:
        if stop.is_set():
            return None
        try:
            chunk = sock.recv(want)
        except socket.timeout:
            if started and time.monotonic() - last > read_timeout_s:
                raise WireError("truncated message (stalled)", resync=True, kind="truncated") from None
            continue
        except OSError as exc:             # reset by the peer
            if started and not stop.is_set():
                raise WireError(f"truncated message ({exc.strerror or 'connection reset'})", resync=True,
                                kind="truncated") from None
            return None
        if chunk:
            return chunk
        if started:
            raise WireError("truncated message (connection closed)", resync=True, kind="truncated")
        return None


def read_message(sock: socket.socket, stop: threading.Event, limit_for: Callable[[str], int],
                 read_timeout_s: float, keep: Callable[[Header], bool] = lambda head: True
                 ) -> tuple[Header, bytes | bytearray | None] | None:
    """The next whole message, size-limited and CRC-checked; None on stop or clean close.

    A message whose header ``keep`` refuses (a type or device the caller does not use) is
    read past and returned with body None (its CRC is not checked: nothing of it is used)."""
    raw = recv_exact(sock, HEADER.size, stop, read_timeout_s, idle_ok=True)
    if raw is None:
        return None
    head = parse_header(bytes(raw), limit_for)
    if not keep(head):
        return (head, None) if discard_exact(sock, head.body_size, stop, read_timeout_s) else None
    body = recv_exact(sock, head.body_size, stop, read_timeout_s, idle_ok=False)
    if body is None:
        return None
    if CRC64(body) != head.crc:
        raise WireError("bad CRC", resync=False, device=head.device, kind="bad_crc")
    return head, body


def parse_metadata(blob: bytes) -> dict[str, str]:
    """v2 metadata: count, then (key size, encoding, value size) entries, then keys and values."""
    if len(blob) < 2:
        raise ValueError("metadata header too short")
    (n,) = struct.unpack_from(">H", blob, 0)
    if 2 + 8 * n > len(blob):
        raise ValueError("metadata index overruns the body")
    off, entries = 2, []
    for _ in range(n):
        entries.append(struct.unpack_from(">HHI", blob, off))
        off += 8
    out = {}
    for ksize, _enc, vsize in entries:
        if off + ksize + vsize > len(blob):
            raise ValueError("metadata overruns the body")
        key = blob[off:off + ksize].decode("utf-8", "replace")
        out[key] = blob[off + ksize:off + ksize + vsize].decode("utf-8", "replace")
        off += ksize + vsize
    return out


def split_body(head: Header, body: bytes) -> tuple[bytes, dict[str, str]]:
    """(content, metadata) of a body: v2 bodies carry an extended header and metadata."""
    if head.version < 2:
        return body, {}
    if len(body) < EXT_HEADER.size:
        raise ValueError("body shorter than the extended header")
    ext, mh, mb, _ = EXT_HEADER.unpack_from(body, 0)
    if ext < EXT_HEADER.size or ext + mh + mb > len(body):
        raise ValueError("extended header sizes do not fit the body")
    meta = parse_metadata(body[len(body) - mh - mb:]) if mh + mb else {}
    return body[ext:len(body) - mh - mb], meta


def _matrix(v) -> list[list[float]]:
    """The 12 TRANSFORM floats (column-major rotation, then translation) as a 4x4."""
    return [[v[0], v[3], v[6], v[9]], [v[1], v[4], v[7], v[10]], [v[2], v[5], v[8], v[11]],
            [0.0, 0.0, 0.0, 1.0]]


def decode_transform(content: bytes) -> list[list[float]]:
    """A TRANSFORM content (48 bytes) as a 4x4 (rows); ValueError if the size is wrong."""
    if len(content) != TRANSFORM.size:
        raise ValueError(f"TRANSFORM content of {len(content)} bytes, not {TRANSFORM.size}")
    return _matrix(TRANSFORM.unpack(content))


def decode_tdata(content: bytes) -> list[tuple[str, str, list[list[float]]]]:
    """A TDATA content (several tools in one message, 70 bytes each) as (name, type, 4x4)."""
    n, rest = divmod(len(content), TDATA_ELEMENT.size)
    if rest or n == 0:
        raise ValueError(f"TDATA content of {len(content)} bytes is not a whole number of "
                         f"{TDATA_ELEMENT.size}-byte elements")
    out = []
    for i in range(n):
        raw_name, kind, _, *v = TDATA_ELEMENT.unpack_from(content, i * TDATA_ELEMENT.size)
        name = ascii_name(raw_name)
        if not name:
            raise ValueError(f"TDATA element {i}: name is not ASCII")
        out.append((name, TDATA_TYPES.get(kind, f"type {kind}"), _matrix(v)))
    return out


def client_loop(host: str, port: int, settings: IgtlTracking, stop: threading.Event,
                session: Callable[[socket.socket], bool], name: str,
                on_event: Callable[[str], None] = lambda what: None) -> None:
    """Connect to ``host:port`` until ``stop``; run ``session(sock)`` on each connection.

    ``session`` returns True if the connection delivered something useful (the back-off
    resets to ``reconnect_min_s``), else the delay doubles up to ``reconnect_max_s``.
    ``on_event`` hears "connect_failure", "connected", "disconnected" (for counters)."""
    delay = settings.reconnect_min_s
    while not stop.is_set():
        try:
            sock = socket.create_connection((host, port), timeout=settings.connect_timeout_s)
        except OSError as exc:
            log.debug("%s: connect failed (%s); retry in %.2f s", name, exc, delay)
            on_event("connect_failure")
            stop.wait(delay)
            delay = min(delay * 2, settings.reconnect_max_s)
            continue
        sock.settimeout(0.1)
        on_event("connected")
        try:
            useful = session(sock)
        finally:
            on_event("disconnected")
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()
        if stop.is_set():
            break
        delay = settings.reconnect_min_s if useful else min(delay * 2, settings.reconnect_max_s)
        log.info("%s: connection closed; reconnecting in %.2f s", name, delay)
        stop.wait(delay)
