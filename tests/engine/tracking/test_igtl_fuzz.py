"""OpenIGTLink fuzzing in CI: thousands of mutated messages into the real tracking client and
IMAGE source (the full 100 000 run is bench/igtl_fuzz.py), plus the reader's memory rule.

The peer (tests/peers/igtl_fuzzer.py) runs in its own process and keeps books; the receiver
must count every rejection by kind exactly as the books say, deliver exactly the valid poses
sent (in order, on our clock), reconnect after every broken stream, never crash, and never
hold what a header merely claims (traced memory).
"""

import importlib.util
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pyigtl
import pytest

from engine.config import IgtlTracking
from engine.igtl_wire import decode_tdata
from engine.tracking.igtl_client import IgtlClient
from peers import igtl_mutations as mu
from peers.igtl_fuzzer import IMAGE_ITEMS, IMAGE_TERMINALS
from peers.one_shot import OneShotServer

ROOT = Path(__file__).resolve().parents[3]


def bench_module():
    spec = importlib.util.spec_from_file_location("igtl_fuzz", ROOT / "bench" / "igtl_fuzz.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# -- the fuzzer's own messages are real OpenIGTLink ----------------------------------------

def test_the_fuzzers_builders_agree_with_pyigtl():
    m = np.eye(4)
    m[:3, 3] = [12.0, -3.5, 7.0]
    ours = mu.transform_msg(m, "CarmToTracker", 1_700_000_000.5)
    theirs = pyigtl.TransformMessage(m, device_name="CarmToTracker", timestamp=1_700_000_000.5).pack()
    assert ours == theirs
    v2 = mu.transform_msg(m, "CarmToTracker", 1_700_000_000.5, version=2, status="INVALID")
    msg = pyigtl.MessageBase.parse_header(v2[:58])
    got = pyigtl.TransformMessage()
    got.unpack(msg, v2[58:])
    assert np.allclose(got.matrix, m) and got.metadata["TransformStatus"] == "INVALID"
    a = np.arange(12, dtype=np.uint16).reshape(3, 4)
    raw = mu.image_msg(a, "XRay", 5.0)
    img = pyigtl.ImageMessage()
    img.unpack(pyigtl.MessageBase.parse_header(raw[:58]), raw[58:])
    assert np.array_equal(np.asarray(img.image)[0], a)
    tools = [("A", m), ("B", np.eye(4))]
    assert [(n, np.allclose(t, w)) for (n, _, t), (_, w) in zip(decode_tdata(mu.tdata_msg(tools, 1.0)[58:]),
                                                              tools)] == [("A", True), ("B", True)]


# -- the fuzz runs --------------------------------------------------------------------------

@pytest.mark.parametrize("mode, mutated, seed", [("tracking", 3000, 7), ("image", 1500, 8)])
def test_fuzzing_mutated_messages_interleaved_with_valid_traffic(mode, mutated, seed):
    r = bench_module().fuzz(mutated, seed, mode)
    assert r["passed"], r["failures"]
    assert r["mutated"] >= mutated and r["crashes"] == 0 and r["reader_alive"]
    assert r["valid_ratio"] == 1.0                         # every valid pose (image) sent was delivered
    assert r["traced_peak_mib"] < 4.0
    catalogue = (mu.TRACKING_ITEMS + mu.TERMINAL_ITEMS) if mode == "tracking" else (IMAGE_ITEMS + IMAGE_TERMINALS)
    sent = set(r["kinds_sent"])
    names = {fn(np.random.default_rng(0), mu.Context(("A", "B", "C"), lambda: 0.0)).kind for fn, w in catalogue
             if w >= 1}
    assert names <= sent, f"mutations never drawn: {names - sent}"
    for kind in ("bad_header", "oversize", "truncated", "bad_crc", "malformed"):
        assert r["counters"].get(f"rejected_{kind}", 0) > 0, kind


# -- the tracking connection reads past big messages it does not use, and refuses lies ------

def test_a_big_image_on_the_tracking_connection_is_read_past_not_held():
    m = np.eye(4)
    m[:3, 3] = [1.0, 2.0, 3.0]
    big = 20 << 20
    payload = (mu.transform_msg(m, "CarmToTracker", 0.0) + mu.message("IMAGE", "Video", bytes(big), 0.0)
               + mu.transform_msg(m, "CarmToTracker", 0.0)
               # a small-message type claiming a megabyte is a lie, not a megabyte to read (resync)
               + mu.message("STRING", "Text", b"", 0.0, size=1 << 20) + bytes(1 << 20))
    srv = OneShotServer(payload, hold_s=10.0)
    client = IgtlClient("127.0.0.1", srv.port, IgtlTracking(reconnect_min_s=1.0, read_timeout_s=0.5))
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    client.start()
    try:
        end = time.monotonic() + 15
        while client.stats().extra.get("rejected_oversize", 0) == 0 and time.monotonic() < end:
            time.sleep(0.01)
        peak = (tracemalloc.get_traced_memory()[1] - base) / 2 ** 20
    finally:
        tracemalloc.stop()
        client.stop()
        srv.close()
    st = client.stats()
    assert st.markers["CarmToTracker"].received == 2
    assert st.extra["ignored"] == 1 and st.extra["rejected_oversize"] == 1
    assert peak < 1.0, f"{peak:.1f} MiB held for a 20 MiB image nobody uses"
