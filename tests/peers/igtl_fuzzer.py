"""A loopback OpenIGTLink peer that sends valid traffic mixed with mutated messages, and keeps the books.

Like a tracker or C-arm bridge gone bad: it listens on 127.0.0.1, serves one connection at a
time, and on each sends a random run of items from a catalogue (``igtl_mutations``: valid
poses, bad CRCs, NaN and non-rigid matrices, short and malformed contents, foreign devices,
other and unknown types, big IMAGEs the tracking client must read past) that ends with one
*terminal* event — garbage bytes, a garbage header, an oversize claim, a message cut off,
a stall, or the connection dropped (closed or reset) — after which it sends nothing more on
that connection. So every item before the terminal one must be read and judged by a correct
receiver, and the books (``expected`` counters, valid ``(device, seq)`` sent, connections)
can be compared exactly with what the receiver counted and delivered.

Modes: ``tracking`` (for ``IgtlClient``) and ``image`` (for ``IgtlImageSource``: valid IMAGEs
of device ``XRay`` carry their sequence number in pixels (0, 0) and (0, 1)).

    python tests/peers/igtl_fuzzer.py --mutated N --books FILE [--seed S] [--mode tracking|image]

prints ``{"port": P}``, serves until N mutated messages are sent (valid ones between them;
dropped connections are counted apart) and the last connection ends, writes the books to
FILE as JSON and prints ``{"done": true}`` (a separate process, so the receiver's memory is
its own, and the books stay out of it until it has been measured).
"""

from __future__ import annotations

import argparse
import fcntl
import json
import socket
import struct
import sys
import termios
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from peers import igtl_mutations as mu  # noqa: E402

DEVICES = ("CarmToTracker", "PatientToTracker", "CannulaToTracker")
IMAGE_DEVICE = "XRay"
VALID_KINDS = ("valid_transform", "valid_tdata", "not_visible", "valid_image")   # the valid traffic


# -- the image catalogue (IgtlImageSource) ---------------------------------------------------

def valid_image(rng, ctx):
    seq = ctx.next_seq()
    h, w = (int(x) for x in rng.integers(8, 65, 2))
    a = rng.integers(0, 4096, (h, w)).astype(np.uint16)
    a[0, 0], a[0, 1] = seq & 0xFFFF, seq >> 16
    return mu.Item("valid_image", mu.image_msg(a, IMAGE_DEVICE, ctx.clock()), valid=[(IMAGE_DEVICE, seq)])


def skipped_image(rng, ctx):
    r = rng.random()
    if r < 0.4:
        data = mu.image_msg(np.zeros((16, 16), np.uint16), "Video", mu.wild_time(rng))   # another device
    elif r < 0.8:
        data = mu.transform_msg(mu.pose(rng, -1, 0), DEVICES[0], mu.wild_time(rng))
    else:
        data = mu.message("STATUS", "Server", rng.bytes(40), mu.wild_time(rng))
    return mu.Item("skipped", data, {"skipped": 1})


def bad_image(rng, ctx):
    """An IMAGE that frames right (honest size and CRC) but is not one greyscale 2D frame."""
    a = np.ones((16, 16), np.uint16)
    r = int(rng.integers(6))
    if r == 0:
        data = mu.image_msg(a, IMAGE_DEVICE, mu.wild_time(rng), scalar=99)              # unknown scalar type
    elif r == 1:
        data = mu.image_msg(a, IMAGE_DEVICE, mu.wild_time(rng), components=3)           # colour / size mismatch
    elif r == 2:
        data = mu.image_msg(a, IMAGE_DEVICE, mu.wild_time(rng), subvolume=(4, 4, 1))   # a subvolume
    elif r == 3:
        f = np.ones((16, 16), np.float32)
        f[3, 3] = np.nan
        data = mu.image_msg(f, IMAGE_DEVICE, mu.wild_time(rng))                         # NaN pixels
    elif r == 4:
        data = mu.message("IMAGE", IMAGE_DEVICE, rng.bytes(int(rng.integers(0, 72))), mu.wild_time(rng))
    else:
        data = mu.image_msg(np.ones((1, 16), np.uint16), IMAGE_DEVICE, mu.wild_time(rng))  # one row
    return mu.Item("bad_image", data, {"rejected_malformed": 1})


def bad_crc_image(rng, ctx):
    raw = bytearray(mu.image_msg(np.ones((8, 8), np.uint16), IMAGE_DEVICE, mu.wild_time(rng)))
    raw[-1] ^= 0x01
    return mu.Item("bad_crc", bytes(raw), {"rejected_bad_crc": 1})


IMAGE_ITEMS = [(valid_image, 30), (skipped_image, 10), (bad_image, 10), (bad_crc_image, 6)]
IMAGE_TERMINALS = [(mu.random_bytes, 5), (mu.random_header, 4), (mu.oversize, 5), (mu.cut_off, 8),
                   (mu.huge_partial, 2), (mu.stall, 0.3), (mu.dropped, 5)]


def _hex_addr(addr) -> str:
    ip, port = addr[:2]
    return "".join(f"{int(b):02X}" for b in reversed(ip.split("."))) + f":{port:04X}"


def receiver_unread(conn) -> int | None:
    """Bytes the other end of a loopback connection has received but not read (None: not found)."""
    mine, theirs = _hex_addr(conn.getsockname()), _hex_addr(conn.getpeername())
    with open("/proc/net/tcp") as f:
        for line in f:
            parts = line.split()
            if len(parts) > 4 and parts[1] == theirs and parts[2] == mine:
                return int(parts[4].split(":")[1], 16)
    return None


class FuzzPeer:
    """Serves until ``mutated`` mutated messages went out (with valid ones between), then
    stops; ``books()`` when done.

    ``mean_run``: mean items per connection before its terminal event. ``clock``: the peer's
    own clock for valid messages (default: Unix time an hour ahead, as a tracker PC may be)."""

    def __init__(self, mutated: int, seed: int = 0, mode: str = "tracking", mean_run: float = 30.0,
                 devices=DEVICES, clock=None):
        if mode not in ("tracking", "image"):
            raise ValueError(f"mode must be 'tracking' or 'image', not {mode!r}")
        self.target, self.mode, self.mean_run = int(mutated), mode, float(mean_run)
        self.rng = np.random.default_rng(seed)
        self.ctx = mu.Context(tuple(devices), clock or (lambda: time.time() + 3600.0))
        items, terminals = (mu.TRACKING_ITEMS, mu.TERMINAL_ITEMS) if mode == "tracking" else \
            (IMAGE_ITEMS, IMAGE_TERMINALS)
        self._items = self._table(items)
        self._terminals = self._table(terminals)
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.sent = 0
        self.mutated = 0
        self.kinds: Counter = Counter()
        self.expected: Counter = Counter()
        self.valid: dict[str, list[int]] = {}
        self.invisible: Counter = Counter()
        self.connections = 0
        self.bytes_sent = 0
        self.connected_s = 0.0
        self.done = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="test-igtl-fuzzer", daemon=True)

    @staticmethod
    def _table(entries):
        fns = [f for f, _ in entries]
        w = np.array([w for _, w in entries], float)
        return fns, w / w.sum()

    def start(self) -> "FuzzPeer":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10.0)
        self.sock.close()

    def _pick(self, table):
        fns, p = table
        return fns[int(self.rng.choice(len(fns), p=p))](self.rng, self.ctx)

    def _script(self) -> list:
        n = int(self.rng.geometric(1.0 / self.mean_run)) - 1
        return [self._pick(self._items) for _ in range(n)] + [self._pick(self._terminals)]

    def _book(self, item) -> None:
        self.kinds[item.kind] += 1
        self.expected.update(item.expect)
        for dev, seq in item.valid:
            self.valid.setdefault(dev, []).append(seq)
        self.invisible.update(item.invisible)
        self.sent += item.kind != "dropped"
        self.mutated += item.kind not in VALID_KINDS + ("dropped",)

    def _run(self) -> None:
        while not self._stop.is_set() and self.mutated < self.target:
            try:
                conn, _ = self.sock.accept()
            except socket.timeout:
                continue
            self.connections += 1
            t0 = time.monotonic()
            with conn:
                self._serve(conn)
            self.connected_s += time.monotonic() - t0
        self.done.set()

    def _serve(self, conn) -> None:
        script = self._script()
        data = b"".join(it.data for it in script)
        try:
            conn.sendall(data)
        except OSError:               # the receiver broke off early: what it missed is on the books
            self.kinds["peer_send_failed"] += 1
        self.bytes_sent += len(data)
        for it in script:
            self._book(it)
        last = script[-1]
        if last.then == "stall":
            conn.settimeout(0.05)
            end = time.monotonic() + 30.0
            while not self._stop.is_set() and time.monotonic() < end:     # until the receiver gives up
                try:
                    if conn.recv(1) == b"":
                        break
                except socket.timeout:
                    continue
                except OSError:
                    break
        elif last.then == "reset" and data:         # (a reset of a connection that sent nothing: a close)
            self._drain(conn)
            conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))   # RST, not FIN

    def _drain(self, conn, timeout_s: float = 10.0) -> None:
        """Wait until the receiver has *read* every byte sent: a reset discards what its
        kernel still holds, and one that beats its ``connect()`` to the error check fails the
        connection (the books would say sent what it never saw). Our send queue empty, then
        its receive queue (``/proc/net/tcp``: the receiver's socket is on this machine)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not self._stop.is_set():
            if struct.unpack("i", fcntl.ioctl(conn.fileno(), termios.TIOCOUTQ, b"\0\0\0\0"))[0] == 0 \
                    and receiver_unread(conn) == 0:
                return
            time.sleep(0.001)


    def books(self) -> dict:
        """What was sent: per-kind items, expected receiver counters, valid (device -> seqs)."""
        return {"mode": self.mode, "messages": self.sent, "mutated": self.mutated,
                "valid_messages": self.sent - self.mutated, "dropped": self.kinds["dropped"],
                "connections": self.connections,
                "bytes_sent": self.bytes_sent, "connected_s": round(self.connected_s, 3),
                "kinds": dict(self.kinds), "expected": dict(self.expected), "valid": self.valid,
                "invisible": dict(self.invisible)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mutated", type=int, required=True, help="mutated messages to send")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mode", default="tracking", choices=("tracking", "image"))
    ap.add_argument("--mean-run", type=float, default=30.0)
    ap.add_argument("--books", type=Path, required=True, help="where the books go (JSON)")
    a = ap.parse_args(argv)
    peer = FuzzPeer(a.mutated, a.seed, a.mode, a.mean_run).start()
    print(json.dumps({"port": peer.port}), flush=True)
    peer.done.wait()
    peer.stop()
    a.books.write_text(json.dumps(peer.books()))
    print(json.dumps({"done": True}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
