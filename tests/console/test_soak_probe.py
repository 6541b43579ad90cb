"""bench/soak.py's probes and verdict: its sampling reads the real console's queues and
counters (it once read a private attribute that a refactor removed, and once a marker's
count before the tracker's first sample: both found only by running the 10-minute soak),
and its verdict on synthetic samples with known answers."""

import dataclasses
import importlib.util
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from engine.ct.phantom import build_phantom
from engine.ct.source import LoadedCT
from tests.running_console import running_console

ROOT = Path(__file__).resolve().parents[2]


def soak_module():
    sys.path.insert(0, str(ROOT / "bench"))
    try:
        spec = importlib.util.spec_from_file_location("soak_under_test", ROOT / "bench" / "soak.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod
    finally:
        sys.path.remove(str(ROOT / "bench"))


def test_the_queue_probe_reads_a_running_console(qtbot, tmp_path):
    from engine.config import load_config

    soak = soak_module()
    cfg = load_config(ROOT / "config" / "default.yaml")
    cfg = dataclasses.replace(cfg, session=dataclasses.replace(cfg.session, folder=str(tmp_path), min_free_gb=0.0),
                              xray=dataclasses.replace(cfg.xray, image_px=256),
                              drr=dataclasses.replace(cfg.drr, preview_px=128))
    vol, plans = build_phantom(2.0)
    with running_console(qtbot, cfg, tmp_path / "s", LoadedCT(vol, plans, "phantom 2 mm")) as capp:
        first = soak.sample(capp, 0.0, 0)         # at once: maybe before the tracker's first sample
        assert first["tracking_received"] >= 0 and set(first) >= {"rss_mb", "fds", "native_threads", "block_ms"}
        capp.stack.procedure.do("select_side", "left")
        capp.stack.procedure.do("capture")
        assert capp.stack.procedure.wait_until_idle(30)
        qtbot.waitUntil(lambda: soak.sample(capp, 1.0, 1)["tracking_received"] > 0, timeout=5000)
        q = soak.queues(capp)
        assert set(q) == {"bridge", "procedure", "engine_results", "tracker_pending"}
        assert q["procedure"] == 0 and all(isinstance(v, int) and v >= 0 for v in q.values())
        assert soak.rss_mb() > 50 and soak.native_threads() >= 4


def samples(per_shot_mb=0.0, drift_mb=0.0, fds=20):
    """12 minutes sampled every 5 s: a shot every 20 s; RSS 1000 MB + per shot + a drift."""
    out = []
    for i in range(0, 145):
        t = 5.0 * i
        shots = int(t // 20)
        out.append({"t": t, "rss_mb": 1000 + per_shot_mb * shots + drift_mb * t / 720, "fds": fds,
                    "py_threads": 10, "native_threads": 30, "shots": shots, "frames": int(30 * t),
                    "block_ms": 20.0, "tracking_received": int(60 * t), "bridge": 0, "procedure": 0,
                    "engine_results": 0, "tracker_pending": 2})
    return out


@pytest.mark.parametrize("per_shot, drift, rss_ok, rss_wo_ok", [
    (0.0, 0.0, True, True),
    (3.2, 0.0, False, True),      # 26 shots after the first minute x 3.2 MB = 8.3 % of 1000 MB
    # a leak by time alone fails the verdict; with shots at a steady rate the per-shot slope
    # takes it up (time and shots are collinear), so the split is not asserted
    (0.0, 80.0, False, None),
])
def test_the_verdict_on_known_growth(per_shot, drift, rss_ok, rss_wo_ok):
    soak = soak_module()
    a = SimpleNamespace(minutes=12, warmup_s=60, shot_every_s=20)
    lat = [(float(t), 40.0) for t in range(0, 720)]
    out = soak.judge(a, samples(per_shot, drift), lat, shots=36, on_disk=36, overflows=0)
    assert out["verdict"]["rss_growth_below_5_percent"] is rss_ok
    if rss_wo_ok is not None:
        assert out["rss_per_shot_mb"] == pytest.approx(per_shot, abs=0.05)
        assert out["verdict"]["rss_growth_without_shots_below_5_percent"] is rss_wo_ok
    assert out["verdict"]["no_queue_growth"] and out["verdict"]["latency_p95_stable"]
    assert out["preview_fps"] == pytest.approx(30.0) and out["tracking_rate_hz"] == pytest.approx(60.0)
    lost = soak.judge(a, samples(), lat, shots=36, on_disk=35, overflows=0)
    assert lost["verdict"]["all_shots_on_disk"] is False
