"""OpenIGTLink messages built byte by byte, valid and mutated, with what a receiver must make of each.

Written from the protocol specification (header: version, type, device name, 32.32 fixed
point timestamp, body size, CRC-64 ECMA-182 of the body; v2 bodies: a 12-byte extended
header, the content, then the metadata index and values), not from the project's reader,
so the fuzzer is an independent oracle. ``tests/engine/tracking/test_igtl_fuzz.py`` checks the
builders against pyigtl's own packing.

Each mutation is a function ``(rng, ctx) -> Item``: the bytes, the rejection kind a correct
receiver counts (``expect``: ``{"rejected_bad_crc": 1, ...}`` in the tracking client's
counter names), and whether the stream is broken after it (``terminal``: the receiver must
close and reconnect; the peer then sends nothing more on that connection). Valid poses carry
their sequence number in x (exact in float32 up to 2**24) and the device index in y, so a
receiver that delivers anything but what was validly sent is caught; mutated poses carry a
negative x.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np
from pyigtl.messages import CRC64

HEAD = struct.Struct(">H12s20sIIQQ")
SMALL_LIMIT = 65536                  # the client's max_transform_body_bytes (default)
BULK_LIMIT = 64 << 20                # its max_body_bytes (default)


@dataclass
class Item:
    """One fuzzer message: ``data`` to send; ``expect`` counters; ``valid`` poses
    (device, seq); ``invisible`` devices reported not visible; ``terminal``; ``then``:
    what the peer does after a terminal item ("close", "reset", "stall")."""

    kind: str
    data: bytes
    expect: dict = field(default_factory=dict)
    valid: list = field(default_factory=list)
    invisible: list = field(default_factory=list)
    terminal: bool = False
    then: str = "close"


def timestamp_fields(t: float) -> tuple[int, int]:
    sec = int(t) & 0xFFFFFFFF
    return sec, int((t - int(t)) * 4294967296.0) & 0xFFFFFFFF


def message(mtype: str, device: str, body: bytes, t: float, version: int = 1, size: int | None = None,
            crc: int | None = None, raw_type: bytes | None = None, raw_device: bytes | None = None) -> bytes:
    """Header + body; ``size`` / ``crc`` / ``raw_*`` override the honest values."""
    sec, frac = timestamp_fields(t)
    return HEAD.pack(version, raw_type if raw_type is not None else mtype.encode("ascii"),
                     raw_device if raw_device is not None else device.encode("ascii"), sec, frac,
                     len(body) if size is None else size, CRC64(body) if crc is None else crc) + body


def transform_floats(m) -> list[float]:
    """The 12 TRANSFORM floats of a 4x4: rotation column by column, then translation."""
    m = np.asarray(m, float)
    return [m[0, 0], m[1, 0], m[2, 0], m[0, 1], m[1, 1], m[2, 1], m[0, 2], m[1, 2], m[2, 2],
            m[0, 3], m[1, 3], m[2, 3]]


def v2_body(content: bytes, metadata: dict[str, str] | None = None, ext: int = 12,
            meta_header: int | None = None, meta_body: int | None = None) -> bytes:
    """A version-2 body: extended header, content, metadata (sizes overridable)."""
    keys = [(k.encode(), v.encode()) for k, v in (metadata or {}).items()]
    index = struct.pack(">H", len(keys)) + b"".join(struct.pack(">HHI", len(k), 3, len(v)) for k, v in keys)
    values = b"".join(k + v for k, v in keys)
    mh = len(index) if keys and meta_header is None else (meta_header or 0)
    mb = len(values) if keys and meta_body is None else (meta_body or 0)
    return struct.pack(">HHII", ext, mh, mb, 0) + content + (index + values if keys else b"")


def pose(rng, seq: float, dev_index: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    m[:3, 3] = [seq, 1000.0 * dev_index, 7.0]
    return m


def transform_msg(m, device: str, t: float, version: int = 1, status: str | None = None) -> bytes:
    content = struct.pack(">12f", *transform_floats(m))
    if version == 2:
        content = v2_body(content, {"TransformStatus": status or "OK"})
    return message("TRANSFORM", device, content, t, version)


def tdata_msg(tools, t: float, device: str = "Tracker", raw_names=None) -> bytes:
    """A v1 TDATA message: 70-byte elements (name, type 2 = 6D, reserved, 12 floats)."""
    body = b""
    for i, (name, m) in enumerate(tools):
        nm = raw_names[i] if raw_names else name.encode("ascii")
        with np.errstate(invalid="ignore", over="ignore"):
            body += struct.pack(">20sBB12f", nm, 2, 0, *transform_floats(m))
    return message("TDATA", device, body, t)


def image_msg(arr: np.ndarray, device: str, t: float, scalar: int | None = None, components: int = 1,
              subvolume=None) -> bytes:
    """A v1 IMAGE message of a (H, W) array (i = columns, j = rows, k = 1), big-endian data."""
    h, w = arr.shape
    types = {np.dtype(np.uint8): 3, np.dtype(np.uint16): 5, np.dtype(np.float32): 10}
    st = types[arr.dtype] if scalar is None else scalar
    size = (w, h, 1)
    sub = subvolume or size
    head = struct.pack(">HBBBBHHH12fHHHHHH", 1, components, st, 1, 1, *size,
                       1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, *sub)
    return message("IMAGE", device, head + arr.astype(arr.dtype.newbyteorder(">")).tobytes(), t)


@dataclass
class Context:
    """What the mutations need: our device names, the peer's clock, a sequence counter."""

    devices: tuple[str, ...]
    clock: object                   # () -> the peer's own time (seconds)
    seq: int = 0

    def next_seq(self) -> int:
        self.seq += 1
        return self.seq


def wild_time(rng) -> float:
    return float(rng.uniform(0, 2 ** 32 - 1))


def pick_device(rng, ctx) -> tuple[int, str]:
    i = int(rng.integers(len(ctx.devices)))
    return i, ctx.devices[i]


# -- the tracking catalogue: what a PLUS-like tracker might send, and what it must not ------

def valid_transform(rng, ctx):
    i, dev = pick_device(rng, ctx)
    seq = ctx.next_seq()
    return Item("valid_transform", transform_msg(pose(rng, seq, i), dev, ctx.clock(), int(rng.integers(1, 3))),
                valid=[(dev, seq)])


def valid_tdata(rng, ctx):
    seq = ctx.next_seq()
    tools = [(d, pose(rng, seq, i)) for i, d in enumerate(ctx.devices)]
    return Item("valid_tdata", tdata_msg(tools, ctx.clock()), valid=[(d, seq) for d in ctx.devices])


def not_visible(rng, ctx):
    i, dev = pick_device(rng, ctx)
    status = str(rng.choice(["INVALID", "MISSING", "OUT_OF_VIEW", "UNKNOWN"]))
    return Item("not_visible", transform_msg(pose(rng, -1, i), dev, ctx.clock(), 2, status), invisible=[dev])


def bad_crc(rng, ctx):
    i, dev = pick_device(rng, ctx)
    raw = bytearray(transform_msg(pose(rng, -ctx.next_seq(), i), dev, wild_time(rng), int(rng.integers(1, 3))))
    if rng.random() < 0.5:
        bit = int(rng.integers(58 * 8, len(raw) * 8))           # a flipped bit in the body
        raw[bit // 8] ^= 1 << (bit % 8)
    else:
        raw[50:58] = rng.bytes(8)                               # a wrong CRC field
    return Item("bad_crc", bytes(raw), {"rejected_bad_crc": 1})


def nan_transform(rng, ctx):
    i, dev = pick_device(rng, ctx)
    m = pose(rng, -ctx.next_seq(), i)
    r, c = int(rng.integers(3)), int(rng.integers(4))
    m[r, c] = float(rng.choice([np.nan, np.inf, -np.inf]))
    return Item("nan", transform_msg(m, dev, wild_time(rng), int(rng.integers(1, 3))), {"rejected_nan": 1})


def non_rigid(rng, ctx):
    i, dev = pick_device(rng, ctx)
    m = pose(rng, -ctx.next_seq(), i)
    a = np.eye(3)
    if rng.random() < 0.5:
        a[np.diag_indices(3)] = 1 + rng.uniform(0.01, 1.0, 3) * rng.choice([-1, 1], 3)
    else:
        a[0, 1] = rng.uniform(0.01, 1.0)
    m[:3, :3] = m[:3, :3] @ a
    return Item("non_rigid", transform_msg(m, dev, wild_time(rng)), {"rejected_non_rigid": 1})


def short_transform(rng, ctx):
    n = int(rng.choice([rng.integers(0, 48), rng.integers(49, 400)]))
    return Item("short_transform", message("TRANSFORM", pick_device(rng, ctx)[1], rng.bytes(n), wild_time(rng)),
                {"rejected_malformed": 1})


def tdata_partial(rng, ctx):
    n = int(rng.integers(0, 4)) * 70 + int(rng.integers(1, 70)) if rng.random() < 0.9 else 0
    return Item("tdata_partial", message("TDATA", "Tracker", rng.bytes(n), wild_time(rng)), {"rejected_malformed": 1})


def tdata_bad_name(rng, ctx):
    tools = [(d, pose(rng, -1, i)) for i, d in enumerate(ctx.devices)]
    names = [d.encode() for d in ctx.devices]
    k = int(rng.integers(len(names)))
    names[k] = names[k][:3] + bytes([int(rng.integers(0x80, 0x100))]) + names[k][4:]
    return Item("tdata_bad_name", tdata_msg(tools, wild_time(rng), raw_names=names), {"rejected_malformed": 1})


def tdata_one_nan(rng, ctx):
    seq = ctx.next_seq()
    k = int(rng.integers(len(ctx.devices)))
    tools = []
    for i, d in enumerate(ctx.devices):
        m = pose(rng, seq, i)
        if i == k:
            m[0, 0] = np.nan
        tools.append((d, m))
    return Item("tdata_one_nan", tdata_msg(tools, ctx.clock()), {"rejected_nan": 1},
                valid=[(d, seq) for i, d in enumerate(ctx.devices) if i != k])


def tdata_foreign_tool(rng, ctx):
    seq = ctx.next_seq()
    tools = [(d, pose(rng, seq, i)) for i, d in enumerate(ctx.devices)] + [("StylusTipToStylus", np.eye(4))]
    return Item("tdata_foreign_tool", tdata_msg(tools, ctx.clock()), {"ignored_device": 1},
                valid=[(d, seq) for d in ctx.devices])


def v2_bad_sizes(rng, ctx):
    content = struct.pack(">12f", *transform_floats(pose(rng, -1, 0)))
    if rng.random() < 0.5:
        body = v2_body(content, ext=int(rng.integers(0, 12)))                      # ext header too small
    elif rng.random() < 0.5:
        body = v2_body(content, {"TransformStatus": "OK"}, meta_body=int(rng.integers(100, 60000)))
    else:
        body = struct.pack(">HHII", 12, 2, 0, 0) + content + struct.pack(">H", int(rng.integers(1, 9000)))
    return Item("v2_bad_sizes", message("TRANSFORM", pick_device(rng, ctx)[1], body, wild_time(rng), 2),
                {"rejected_malformed": 1})


def foreign_device(rng, ctx):
    dev = str(rng.choice(["ReferenceToTracker", "StylusTipToStylus", "ProbeToTracker", "X"]))
    return Item("foreign_device", transform_msg(pose(rng, -1, 0), dev, wild_time(rng)), {"ignored_device": 1})


def other_type(rng, ctx):
    kind = rng.integers(3)
    if kind == 0:
        body = struct.pack(">HQ20s", 1, 0, b"OK") + b"all good\0"
        return Item("other_type", message("STATUS", "Server", body, wild_time(rng)), {"ignored": 1})
    if kind == 1:
        return Item("other_type", message("STRING", "Text", struct.pack(">HH", 3, 5) + b"hello", wild_time(rng)),
                    {"ignored": 1})
    name = "".join(chr(c) for c in rng.integers(65, 91, int(rng.integers(1, 13))))
    if name in ("TRANSFORM", "TDATA"):
        name = "Q" + name[:11]
    body = rng.bytes(int(rng.integers(0, 4096)))
    crc = None if rng.random() < 0.5 else int(rng.integers(0, 2 ** 63))          # not checked: ignored
    return Item("other_type", message(name, "Dev", body, wild_time(rng), crc=crc), {"ignored": 1})


def bulk_ignored(rng, ctx):
    """An IMAGE on the tracking connection (PLUS streams video beside its transforms): read
    past, never held. Now and then a big one, to show that it is not kept."""
    n = int(rng.integers(1 << 20, 24 << 20)) if rng.random() < 0.02 else int(rng.integers(0, 200_000))
    body = rng.bytes(n) if n < (1 << 20) else bytes(n)
    return Item("bulk_ignored", message(str(rng.choice(["IMAGE", "VIDEO", "NDARRAY"])), "Video", body,
                                        wild_time(rng)), {"ignored": 1})


# -- terminal: the stream cannot be trusted after these -----------------------------------

def random_bytes(rng, ctx):
    raw = bytearray(rng.bytes(int(rng.integers(58, 4096))))
    if struct.unpack_from(">H", raw)[0] in (1, 2):          # keep the expected kind certain
        raw[0] = 0x80
    return Item("random_bytes", bytes(raw), {"rejected_bad_header": 1}, terminal=True)


def random_header(rng, ctx):
    raw_type = bytearray(b"TRANSFORM".ljust(12, b"\0"))
    raw_dev = bytearray(ctx.devices[0].encode().ljust(20, b"\0"))
    field_, k = (raw_type, int(rng.integers(12))) if rng.random() < 0.5 else (raw_dev, int(rng.integers(20)))
    field_[k] = int(rng.choice([rng.integers(1, 0x20), rng.integers(0x7F, 0x100)]))
    if field_ is raw_type and rng.random() < 0.2:
        field_[:] = bytes(12)                                   # an empty type name
    data = message("TRANSFORM", "", rng.bytes(48), wild_time(rng), int(rng.integers(1, 3)),
                   raw_type=bytes(raw_type), raw_device=bytes(raw_dev))
    return Item("random_header", data, {"rejected_bad_header": 1}, terminal=True)


def oversize(rng, ctx):
    if rng.random() < 0.3:
        mtype, size = str(rng.choice(["IMAGE", "VIDEO"])), int(rng.integers(BULK_LIMIT + 1, 2 ** 63))
    else:
        mtype = str(rng.choice(["TRANSFORM", "TDATA", "STATUS", "STRING", "FOO"]))
        size = int(rng.choice([rng.integers(SMALL_LIMIT + 1, BULK_LIMIT), rng.integers(BULK_LIMIT, 2 ** 63)]))
    data = message(mtype, "Dev", b"", wild_time(rng), size=size) + rng.bytes(int(rng.integers(0, 200)))
    return Item("oversize", data, {"rejected_oversize": 1}, terminal=True)


def cut_off(rng, ctx):
    """A message cut: in its header, in its body, or declaring more than it sends."""
    i, dev = pick_device(rng, ctx)
    full = transform_msg(pose(rng, -1, i), dev, wild_time(rng), int(rng.integers(1, 3)))
    r = rng.random()
    if r < 0.3:
        data = full[:int(rng.integers(1, 58))]
    elif r < 0.7:
        data = full[:int(rng.integers(58, len(full)))]
    else:                                                   # the header claims more than follows
        data = full[:42] + struct.pack(">Q", len(full) - 58 + int(rng.integers(1, 1000))) + full[50:]
    then = str(rng.choice(["close", "reset"], p=[0.7, 0.3]))
    return Item("cut_off", data, {"rejected_truncated": 1}, terminal=True, then=then)


def huge_partial(rng, ctx):
    """A bulk message claiming tens of megabytes, a little of it sent, then the connection drops."""
    size = int(rng.integers(10 << 20, 60 << 20))
    sent = int(rng.integers(0, 1 << 20))
    data = message("IMAGE", "Video", b"", wild_time(rng), size=size) + bytes(sent)
    return Item("huge_partial", data, {"rejected_truncated": 1}, terminal=True,
                then=str(rng.choice(["close", "reset"])))


def stall(rng, ctx):
    full = transform_msg(pose(rng, -1, 0), ctx.devices[0], wild_time(rng))
    return Item("stall", full[:int(rng.integers(1, len(full)))], {"rejected_truncated": 1}, terminal=True,
                then="stall")


def dropped(rng, ctx):
    """The connection drops between messages (a close or a reset): nothing to reject."""
    return Item("dropped", b"", {}, terminal=True, then=str(rng.choice(["close", "reset"])))


# (function, weight); terminal ones end a connection, whose length is geometric
TRACKING_ITEMS = [(valid_transform, 30), (valid_tdata, 10), (not_visible, 2), (bad_crc, 6),
                  (nan_transform, 5), (non_rigid, 5), (short_transform, 4), (tdata_partial, 3),
                  (tdata_bad_name, 2), (tdata_one_nan, 2), (tdata_foreign_tool, 2), (v2_bad_sizes, 3),
                  (foreign_device, 3), (other_type, 4), (bulk_ignored, 2)]
TERMINAL_ITEMS = [(random_bytes, 5), (random_header, 4), (oversize, 5), (cut_off, 8), (huge_partial, 2),
                  (stall, 0.3), (dropped, 5)]
