"""A PLUS-like OpenIGTLink server: its own clock, PLUS's device names, TRANSFORM or TDATA.

As PlusServer does: it listens on a port, sends every tracked transform it knows at a fixed
rate, named ``<Tool>ToTracker``, including tools the console does not use
(``ReferenceToTracker``, ``StylusTipToStylus``); v2 headers with ``TransformStatus``
metadata (TRANSFORM mode) or all tools in one TDATA message; header timestamps on **its**
clock (here: the real wall clock plus ``clock_offset_s``, an hour ahead by default), taken
at acquisition, sent after a random delay of a few milliseconds. Poses come from
``truth(t_monotonic)``; tracker noise added."""

from __future__ import annotations

import socket
import struct
import threading
import time

import numpy as np
import pyigtl
from pyigtl.messages import CRC64


def tdata_message(device: str, tools, timestamp: float) -> bytes:
    """A v1 TDATA message: (name, 4x4) per tool, 70-byte elements (OpenIGTLink spec)."""
    body = b""
    for name, m in tools:
        m = np.asarray(m, float)
        v = [m[0, 0], m[1, 0], m[2, 0], m[0, 1], m[1, 1], m[2, 1], m[0, 2], m[1, 2], m[2, 2],
             m[0, 3], m[1, 3], m[2, 3]]
        body += struct.pack(">20sBB12f", name.encode("ascii"), 2, 0, *v)
    sec = int(timestamp)
    frac = int((timestamp - sec) * 4294967296.0) & 0xFFFFFFFF
    head = struct.pack(">H12s20sIIQQ", 1, b"TDATA", device.encode("ascii"), sec, frac, len(body), CRC64(body))
    return head + body


class PlusLikeServer:
    """Serves one client at a time; ``start()``, ``stop()``; ``sent`` counts pose batches."""

    def __init__(self, truth, markers: dict, rate_hz=50.0, clock_offset_s=3600.0, mode="TRANSFORM",
                 noise_mm=0.05, noise_deg=0.01, seed=0, extra_devices=("ReferenceToTracker", "StylusTipToStylus")):
        self.truth, self.markers, self.rate_hz = truth, dict(markers), rate_hz
        self.clock_offset_s, self.mode = clock_offset_s, mode
        self.noise_mm, self.noise_deg = noise_mm, noise_deg
        self.extra = tuple(extra_devices)
        self.rng = np.random.default_rng(seed)
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="test-plus-server")

    def start(self):
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        self._thread.join(5.0)
        self.sock.close()

    def sender_time(self, t_mono: float) -> float:
        """Its clock at our monotonic time ``t_mono``: wall time, an hour (or so) off."""
        return t_mono + (time.time() - time.monotonic()) + self.clock_offset_s

    def _noisy(self, T):
        from engine.geometry import RigidTransform, rotation_about

        axis = self.rng.normal(size=3)
        R = rotation_about(axis, self.rng.normal(0, self.noise_deg)) @ T.R
        return RigidTransform.from_rt(R, T.t + self.rng.normal(0, self.noise_mm / np.sqrt(3), 3)).matrix

    def _poses(self, t):
        tr = self.truth
        poses = {self.markers["carm"]: tr.carm(t), self.markers["patient"]: tr.T_S_P, self.markers["tool"]: tr.T_S_T}
        out = [(name, self._noisy(T)) for name, T in poses.items()]
        out += [(name, np.eye(4)) for name in self.extra]
        return out

    def _messages(self, t_acq):
        ts = self.sender_time(t_acq)
        tools = self._poses(t_acq)
        if self.mode == "TDATA":
            return tdata_message("Tracker", tools, ts)
        out = b""
        for name, m in tools:
            msg = pyigtl.TransformMessage(m, device_name=name, timestamp=ts)
            msg.header_version = 2
            msg.metadata = {"TransformStatus": "OK"}
            out += msg.pack()
        return out

    def _run(self):
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except socket.timeout:
                continue
            with conn:
                nxt = time.monotonic()
                while not self._stop.is_set():
                    t_acq = time.monotonic()
                    data = self._messages(t_acq)
                    self._stop.wait(float(self.rng.uniform(0.002, 0.012)))       # processing + network
                    try:
                        conn.sendall(data)
                    except OSError:
                        break
                    self.sent += 1
                    nxt += 1.0 / self.rate_hz
                    self._stop.wait(max(0.0, nxt - time.monotonic()))
