"""OpenIGTLink IMAGE source against a loopback server sending good and bad messages."""

import dataclasses
import socket
import struct
import time

import numpy as np
import pyigtl
import pytest

from engine.config import IgtlTracking
from engine.xray.igtl_image import IgtlImageSource
from peers.one_shot import OneShotServer

FAST = IgtlTracking(reconnect_min_s=0.02, reconnect_max_s=0.1, read_timeout_s=0.3, connect_timeout_s=0.5)


def wait_for(cond, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def image_msg(arr, device="XRay", ts=1_700_000_000.25, spacing=None, version=1, metadata=None):
    m = np.eye(4)
    if spacing is not None:
        m[0, 0] = m[1, 1] = spacing
    msg = pyigtl.ImageMessage(arr, ijk_to_world_matrix=m, timestamp=ts, device_name=device)
    msg.header_version = version
    if metadata:
        msg.metadata = metadata
    return msg.pack()


def corrupt_crc(raw: bytes) -> bytes:
    b = bytearray(raw)
    b[-1] ^= 0xFF
    return bytes(b)


def test_round_trip_and_bad_messages(cfg, xray_cfg):
    c = xray_cfg(cfg, source="igtl", igtl={"device": ""})
    c = dataclasses.replace(c, tracking=dataclasses.replace(c.tracking, igtl=FAST))
    a = np.full((1, 40, 60), 100, np.uint16)
    a[0, 5, 17] = 5000                                         # row 5, column 17
    b = np.zeros((40, 60), np.float32)
    b[30, 2] = 7.5
    spacing = cfg.carm.detector_mm / 60
    payload = b"".join([
        pyigtl.TransformMessage(np.eye(4), device_name="CarmToTracker").pack(),     # skipped
        image_msg(a, spacing=spacing),
        corrupt_crc(image_msg(a)),                                                   # bad CRC
        image_msg(np.zeros((1, 8, 8, 3), np.uint8), device="Video"),                # colour: refused
        image_msg(b[None], version=2, metadata={"Modality": "XA"}, ts=1_700_000_001.5),
    ])
    huge = struct.pack(">H12s20sIIQQ", 1, b"IMAGE", b"XRay", 0, 0, 1 << 40, 0)      # oversize body
    srv = OneShotServer(payload + huge)
    src = IgtlImageSource("127.0.0.1", srv.port, c)
    t_start = time.monotonic()
    src.start()
    try:
        assert wait_for(lambda: src.stats().rejected >= 3)
        imgs = src.poll()
    finally:
        src.stop()
        srv.close()
    assert len(imgs) == 2
    first, second = imgs
    assert first.image.dtype == np.uint16 and first.image.shape == (40, 60)
    assert np.unravel_index(np.argmax(first.image), first.image.shape) == (5, 17)
    # the sender's 2023 Unix time is mapped onto our monotonic clock (DESIGN.md "Time")
    assert t_start <= first.t_exposure <= time.monotonic()
    assert first.warnings == [] and first.meta["device"] == "XRay"
    f = cfg.carm.sdd_mm / spacing
    np.testing.assert_allclose(first.K, [[f, 0, 29.5], [0, f, 19.5], [0, 0, 1]])
    assert second.image.dtype == np.float32 and second.image[30, 2] == 7.5
    assert second.meta["metadata"]["Modality"] == "XA"
    assert first.t_exposure <= second.t_exposure <= time.monotonic()
    assert src.clock_offset.offset_s == pytest.approx(time.monotonic() - 1_700_000_001.5, abs=5.0)
    assert src.skipped == 1
    st = src.stats()
    assert st.images == 2 and st.rejected == 3
    assert "limit" in st.last_error


def test_device_filter_and_spacing_warning(cfg, xray_cfg):
    c = xray_cfg(cfg, source="igtl", igtl={"device": "XRay"})
    payload = image_msg(np.ones((1, 16, 16), np.uint16), device="Other") + \
        image_msg(np.ones((1, 16, 16), np.uint16), spacing=0.5)
    srv = OneShotServer(payload)
    src = IgtlImageSource("127.0.0.1", srv.port, c)
    src.start()
    try:
        assert wait_for(lambda: src.stats().images >= 1)
    finally:
        src.stop()
        srv.close()
    (img,) = src.poll()
    assert src.skipped == 1
    assert any("pixel spacing 0.5000 mm" in w for w in img.warnings)


def test_stop_while_disconnected_leaves_no_thread(cfg, xray_cfg):
    s = socket.create_server(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()                                     # nothing listens there now
    c = xray_cfg(cfg, igtl={"server": f"igtl://127.0.0.1:{port}"})
    src = IgtlImageSource.from_config(dataclasses.replace(c, tracking=dataclasses.replace(c.tracking, igtl=FAST)))
    src.start()
    time.sleep(0.05)
    src.stop()
    assert src.poll() == []
