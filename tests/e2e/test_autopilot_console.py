"""``main.py autopilot --out DIR`` (the console, clicked through, offscreen): both sides, left
then right, every view accepted, nothing modal in the way; the screenshots show the images
large (the worked-on pair while hunting, the three views while drilling) and the header's
side badge; every verification shot shows the K-wire on the drawn trajectory."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SIDE_BGR = {"left": (178, 114, 0), "right": (0, 159, 230)}       # #0072B2, #E69F00


def test_console_autopilot_both_sides(tmp_path, demo_config):
    cfg = demo_config(tmp_path / "fast.yaml", **{
        "ct.phantom_voxel_mm": 2.0, "xray.image_px": 384, "session.folder": str(tmp_path / "sessions"),
        "session.min_free_gb": 0.0})                 # CI disks may be small; refusal is tested apart
    out = tmp_path / "run"
    r = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1920x1080x24", sys.executable, str(ROOT / "main.py"),
                        "--config", str(cfg), "autopilot", "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    printed = json.loads(r.stdout)                   # --json: what autopilot.json says, with the report
    assert printed["report"] == report and printed["decisions"] == json.loads((out / "autopilot.json").read_text())["decisions"]
    assert report["schema"] == "report/1" and report["shots_on_disk"] == report["shots_counted"] >= 6   # AP, inlet shared
    for side in ("left", "right"):
        views = report["sides"][side]["views"]
        assert all(views[v]["accepted"] >= 1 for v in ("ap", "inlet", "teardrop")), (side, views)
    # every verification shot shows the wire, on the trajectory within the calibration error
    decisions = json.loads((out / "autopilot.json").read_text())["decisions"]
    verif = [d for d in decisions if d["event"] == "shot" and d["purpose"] == "verification" and d["accepted"]]
    assert {d["side"] for d in verif} == {"left", "right"}
    for d in verif:
        assert d["wire"]["seen"] and d["wire"]["offset_px"] <= 1.7 / (298.0 / 384) + 1.0, d
    shots = sorted((out / "screenshots").glob("*.png"))
    names = [p.name for p in shots]
    assert any("-right-" in n and "-capture" in n for n in names) and any("start_drilling" in n for n in names)
    for name in (n for n in names if "-capture" in n or "start_drilling" in n):
        img = cv2.imread(str(out / "screenshots" / name))
        h, w, _ = img.shape
        assert (h, w) == (1080, 1920)
        side = "right" if "-right-" in name else "left"
        # the side badge in the header (top-left), in its colour
        badge = img[20:110, 10:400].reshape(-1, 3).astype(int)
        assert (np.abs(badge - SIDE_BGR[side]).max(axis=1) < 40).mean() > 0.3, name
        # large images: the big row's pictures (X-ray discs, DRR squares: grey pixels) at least
        # 500 px across while hunting (two panels) and 350 px while drilling (three); the old
        # layout's were 280 px
        widths = picture_widths(img)
        assert widths and widths[0] >= (350 if "start_drilling" in name else 500), (name, widths)
        if "start_drilling" in name:
            assert len(widths) >= 3 and widths[2] >= 350, (name, widths)       # all three views


def picture_widths(img) -> list[int]:
    """Widths of the large grey pictures below the header, largest first."""
    a = img.astype(int)
    grey = (np.abs(a[..., 0] - a[..., 1]) < 12) & (np.abs(a[..., 1] - a[..., 2]) < 12) & (a.max(axis=2) > 45)
    grey[:130] = False
    n, _, stats, _ = cv2.connectedComponentsWithStats(grey.astype(np.uint8), connectivity=8)
    return sorted((int(stats[i, cv2.CC_STAT_WIDTH]) for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] > 20000),
                  reverse=True)
