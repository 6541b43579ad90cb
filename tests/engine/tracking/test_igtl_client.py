"""OpenIGTLink client against a real pyigtl server (60 Hz) and a raw socket server sending bad input.

Real sockets and the real clock on 127.0.0.1, so margins are generous; every thread started
here is stopped here.
"""

import signal
import socket
import struct
import threading
import time

import numpy as np
import pyigtl
import pytest
from pyigtl.messages import CRC64

from engine.config import IgtlTracking
from engine.geometry import rotation_about
from engine.tracking.igtl_client import IgtlClient
from engine.tracking.state import MarkerStates

FAST = IgtlTracking(reconnect_min_s=0.02, reconnect_max_s=0.2, read_timeout_s=0.3, connect_timeout_s=0.5)


def wait_for(cond, timeout=5.0, step=0.01):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return cond()


def matrix(x=0.0, deg=0.0):
    m = np.eye(4)
    m[:3, :3] = rotation_about([0, 0, 1], deg)
    m[:3, 3] = [x, 20.0, 30.0]
    return m


class PyigtlServer:
    """pyigtl's server on a loopback port, run on a thread we own, streaming devices at a rate."""

    def __init__(self, port=0):
        handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
        self.server = pyigtl.OpenIGTLinkServer(port=port, local_server=True, start_now=False)
        for s, h in handlers.items():               # pyigtl installs its own; give ours back
            signal.signal(s, h)
        self.port = self.server.server_address[1]
        self.devices = {"CarmToTracker", "PatientToTracker"}
        self.sent = 0
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self.server.serve_forever, name="test-igtl-serve"),
                         threading.Thread(target=self._stream, name="test-igtl-stream")]
        for t in self._threads:
            t.start()

    def _stream(self):
        k = 0
        while not self._stop.wait(1 / 60):
            if not self.server.is_connected():
                continue
            for d in sorted(self.devices):
                msg = pyigtl.TransformMessage(matrix(x=k * 0.01), device_name=d)
                self.server.send_message(msg, wait=False)
            self.sent += 1
            k += 1

    def stop(self):
        self._stop.set()
        self.server.stop()
        for t in self._threads:
            t.join(2.0)


@pytest.fixture
def pyigtl_server():
    srv = PyigtlServer()
    yield srv
    srv.stop()


def test_streams_at_60_hz_with_poses_and_latency(pyigtl_server):
    client = IgtlClient("127.0.0.1", pyigtl_server.port, FAST)
    client.start()
    try:
        assert wait_for(lambda: client.connected)
        got = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:
            got += client.poll()
            time.sleep(0.01)
        got += client.poll()
    finally:
        client.stop()
    carm = [s for s in got if s.marker == "CarmToTracker"]
    assert 40 <= len(carm) <= 70                                  # ~60 in 1 s on a busy machine
    assert {s.marker for s in got} == {"CarmToTracker", "PatientToTracker"}
    xs = np.array([s.T.t[0] for s in carm])
    assert np.all(np.diff(xs) > 0)                                # in order, none lost
    assert np.allclose(carm[0].T.t[1:], [20.0, 30.0], atol=1e-4)  # float32 on the wire
    lat = [s.latency_s for s in carm]
    assert all(-0.01 < v < 0.5 for v in lat)                      # header timestamps, same host clock
    assert client.stats().markers["CarmToTracker"].rejected == 0


def test_dropped_marker_goes_stale_and_a_restarted_server_is_reconnected(pyigtl_server):
    port = pyigtl_server.port
    client = IgtlClient("127.0.0.1", port, FAST)
    states = MarkerStates(["CarmToTracker", "PatientToTracker"], stale_after_s=0.5)
    client.start()
    srv2 = None
    try:
        assert wait_for(lambda: (states.update(client.poll()) or
                                 states.status("PatientToTracker").state == "ok"))
        pyigtl_server.devices.discard("PatientToTracker")
        t_drop = time.monotonic()
        assert wait_for(lambda: (states.update(client.poll()) or
                                 states.status("PatientToTracker").state == "stale"), timeout=3)
        dt = time.monotonic() - t_drop
        assert 0.4 < dt < 0.6 + 0.4                                # 0.5 s watchdog, generous margin
        assert states.status("CarmToTracker").state == "ok"
        # restart the server on the same port: the client reconnects by itself
        pyigtl_server.stop()
        connects = client.stats().extra.get("connects", 0)
        srv2 = PyigtlServer(port)
        assert wait_for(lambda: client.stats().extra.get("connects", 0) > connects, timeout=5)
        after = client.poll()
        assert wait_for(lambda: after.extend(client.poll()) or len(after) > 5, timeout=3)
        assert {s.marker for s in after} == {"CarmToTracker", "PatientToTracker"}   # the new server sends both
    finally:
        client.stop()
        if srv2 is not None:
            srv2.stop()


def test_crc_is_crc64_ecma_182():
    # the catalogue check value of CRC-64/ECMA-182 (poly 0x42F0E1EBA9EA3693, init 0, no reflection,
    # no final xor), which OpenIGTLink's igtl_util.c table implements
    assert CRC64(b"123456789") == 0x6C40DF5F0B497347


# -- raw server: bad input --------------------------------------------------------------

def packed(device="A", m=None, version=1, metadata=None, timestamp=None):
    msg = pyigtl.TransformMessage(matrix() if m is None else m, device_name=device, timestamp=timestamp)
    msg.header_version = version
    if metadata:
        msg.metadata = dict(metadata)
    return msg.pack()


def with_crc(header_and_body: bytes) -> bytes:
    head, body = header_and_body[:58], header_and_body[58:]
    return head[:50] + struct.pack(">Q", CRC64(body)) + body


def resized(data: bytes, new_body: bytes) -> bytes:
    head = data[:42] + struct.pack(">Q", len(new_body)) + data[50:58]
    return with_crc(head + new_body)


class RawServer:
    """Serves one scripted payload per connection: (bytes, then 'close' | 'stall' | 'hold')."""

    def __init__(self, script):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(4)
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.script = list(script)
        self.served = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="test-raw-igtl")
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except socket.timeout:
                continue
            data, then = self.script[min(self.served, len(self.script) - 1)]
            self.served += 1
            with conn:
                try:
                    conn.sendall(data)
                    if then in ("stall", "hold"):
                        conn.settimeout(0.05)
                        while not self._stop.is_set():
                            try:
                                if conn.recv(1) == b"":
                                    break
                            except socket.timeout:
                                pass
                except OSError:
                    pass

    def stop(self):
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def test_bad_input_is_rejected_and_counted_and_the_client_keeps_running():
    good = packed("A")
    bad_crc = bytearray(packed("A"))
    bad_crc[-1] ^= 0xFF
    nan = np.eye(4)
    nan[0, 3] = np.nan
    wrong_size = resized(good, good[58:] + b"\0\0\0\0")
    string = pyigtl.StringMessage("hello", device_name="Text").pack()
    first = b"".join([
        good, bytes(bad_crc), packed("A", nan), packed("A", np.diag([1.2, 1, 1, 1])), wrong_size,
        packed("B", version=2, metadata={"TransformStatus": "OK", "Note": "v2"}),
        packed("B", version=2, metadata={"TransformStatus": "INVALID"}),
        string, packed("A", timestamp=0.0),
        b"\xde\xad\xbe\xef" * 40,                                   # garbage: resync
    ])
    header_only = good[:58] + good[58:70]
    oversize = good[:42] + struct.pack(">Q", 1 << 30) + good[50:58]
    script = [(first, "close"), (header_only, "close"), (header_only, "stall"), (oversize, "close"),
              (good * 3, "hold")]
    srv = RawServer(script)
    client = IgtlClient("127.0.0.1", srv.port, FAST)
    client.start()
    got = []
    try:
        def done():
            got.extend(client.poll())
            return sum(s.marker == "A" and s.valid for s in got) >= 5
        assert wait_for(done, timeout=8)
        st = client.stats()
    finally:
        client.stop()
        srv.stop()
    a, b = st.markers["A"], st.markers["B"]
    assert a.received == 5                          # good, no-timestamp good, then 3 on the last connection
    assert a.rejected == 4                          # bad CRC, NaN, non-rigid, wrong TRANSFORM size
    assert (b.received, b.invalid) == (1, 1)        # v2 with metadata; TransformStatus INVALID -> not visible
    assert st.rejected == 4                         # garbage, truncated (closed), truncated (stalled), oversize
    assert st.extra["connects"] >= 5 and st.extra["ignored"] == 1
    # the same, by kind (counted by hand from the script above)
    assert {k: v for k, v in st.extra.items() if k.startswith("rejected_")} == {
        "rejected_bad_crc": 1, "rejected_nan": 1, "rejected_non_rigid": 1, "rejected_malformed": 1,
        "rejected_bad_header": 1, "rejected_truncated": 2, "rejected_oversize": 1}
    no_ts = [s for s in got if s.marker == "A" and s.valid and s.latency_s is None]
    assert len(no_ts) == 1                          # timestamp 0: arrival time instead, no latency
    assert [s for s in got if s.marker == "B" and not s.valid][0].reason == "tracker reports INVALID"


def test_queue_overflow_drops_the_oldest_and_counts(monkeypatch):
    srv = RawServer([(b"".join(packed("A", matrix(x=i)) for i in range(50)), "hold")])
    client = IgtlClient("127.0.0.1", srv.port, IgtlTracking(queue_size=16, reconnect_min_s=0.02))
    client.start()
    try:
        assert wait_for(lambda: client.stats().markers.get("A") is not None
                        and client.stats().markers["A"].received == 50)
        out = client.poll()
    finally:
        client.stop()
        srv.stop()
    assert len(out) == 16 and out[-1].T.t[0] == 49.0 and client.stats().overflows == 34


def test_nothing_listening_backs_off_and_stops_promptly():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()                                        # a port with nobody on it
    client = IgtlClient("127.0.0.1", port, FAST)
    client.start()
    time.sleep(0.4)
    t0 = time.monotonic()
    client.stop()
    assert time.monotonic() - t0 < 1.0
    fails = client.stats().extra["connect_failures"]
    assert 2 <= fails <= 12                          # 20 ms doubling to 200 ms, not a busy loop


# -- PLUS as it really sends ----------------------------------------------------------------

@pytest.mark.parametrize("mode", ["TRANSFORM", "TDATA"])
def test_plus_like_server_an_hour_ahead_lands_on_our_clock(mode):
    from engine.config import load_config
    from peers.or_truth import ORTruth
    from peers.plus_server import PlusLikeServer

    cfg = load_config(__import__("pathlib").Path(__file__).resolve().parents[3] / "config" / "default.yaml")
    m = cfg.markers
    truth = ORTruth(cfg.carm.T_C_Source, t0=time.monotonic())
    srv = PlusLikeServer(truth, {"carm": m.carm, "patient": m.patient, "tool": m.tool}, mode=mode).start()
    client = IgtlClient("127.0.0.1", srv.port, FAST, devices=(m.carm, m.patient, m.tool))
    client.start()
    got = []
    try:
        assert wait_for(lambda: got.extend(client.poll()) or len(got) > 60, timeout=8)
    finally:
        client.stop()
        srv.stop()
    now = time.monotonic()
    assert {s.marker for s in got} == {m.carm, m.patient, m.tool}        # PLUS's other tools ignored
    assert client.unknown_devices == ("ReferenceToTracker", "StylusTipToStylus")
    ts = np.array([s.t for s in got])
    assert np.all(ts <= now) and np.all(ts > now - 10)                   # our clock, not the sender's
    st = client.clock_status()
    assert st.mode == "sender" and st.offset_s == pytest.approx(time.monotonic() - time.time() - 3600, abs=0.05)
    # a pose sampled at t on our clock is the true pose at t (the C-arm holding still: within noise)
    held = [s for s in got if s.marker == m.carm and truth.angle(s.t - 0.05) == truth.angle(s.t + 0.05)]
    assert len(held) > 10
    for s in held:
        assert np.linalg.norm(s.T.t - truth.carm(s.t).t) < 0.5
    assert client.stats().markers[m.carm].rejected == 0


def test_tdata_decoding_known_answer():
    from engine.igtl_wire import decode_tdata
    from peers.plus_server import tdata_message

    a = np.eye(4)
    a[:3, 3] = [1, 2, 3]
    b = np.eye(4)
    b[:3, :3] = rotation_about([0, 0, 1], 90.0)
    raw = tdata_message("Tracker", [("CarmToTracker", a), ("PatientToTracker", b)], 10.5)
    out = decode_tdata(raw[58:])
    assert [n for n, _, _ in out] == ["CarmToTracker", "PatientToTracker"]
    assert np.allclose(out[0][2], a, atol=1e-6) and np.allclose(out[1][2], b, atol=1e-6)
    with pytest.raises(ValueError):
        decode_tdata(raw[58:-3])
