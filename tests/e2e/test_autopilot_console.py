"""``main.py autopilot --out DIR`` (the console, clicked through, offscreen): one side, as CI
can afford; the screenshots show the console at each step and the report counts the shots."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def test_console_autopilot_one_side(tmp_path, demo_config):
    cfg = demo_config(tmp_path / "fast.yaml", **{
        "ct.phantom_voxel_mm": 2.0, "xray.image_px": 384, "session.folder": str(tmp_path / "sessions"),
        "session.min_free_gb": 0.0})                 # CI disks may be small; refusal is tested apart
    out = tmp_path / "run"
    r = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1920x1080x24", sys.executable, str(ROOT / "main.py"),
                        "--config", str(cfg), "autopilot", "--out", str(out), "--sides", "left"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    assert report["schema"] == "report/1" and report["shots_on_disk"] == report["shots_counted"] >= 4
    left = report["sides"]["left"]
    assert all(left["views"][v]["accepted"] >= 1 for v in ("ap", "inlet", "teardrop"))
    shots = sorted((out / "screenshots").glob("*.png"))
    names = [p.name for p in shots]
    assert any("-capture" in n for n in names) and any("start_drilling" in n for n in names)
    # a screenshot after drilling started: the window with the VTK view composed in
    drill = cv2.imread(str(next(p for p in shots if "start_drilling" in p.name)))
    assert drill.shape[0] >= 900 and drill.shape[1] >= 1600
    h, w, _ = drill.shape
    top_right = drill[: h // 2, int(w * 0.56): int(w * 0.79)]          # the 3D view: bone drawn
    assert (top_right.min(axis=2) > 150).mean() > 0.02
    cyan = (drill[..., 0] > 190) & (drill[..., 1] > 170) & (drill[..., 2] < 80)   # BGR: overlays
    assert cyan[h // 2:].sum() > 100
