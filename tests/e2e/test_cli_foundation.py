"""main.py as a user runs it: the console opens on the demo; phantom writes a CT that loads
back identically; bad input is one line and exit code 2."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def run(*args, timeout=180, cwd=None, config=None):
    cmd = [sys.executable, str(ROOT / "main.py")]
    if config:
        cmd += ["--config", str(config)]
    return subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


def one_error_line(r):
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert "Traceback" not in r.stderr
    return lines[0]


@pytest.fixture(scope="module")
def phantom_files(tmp_path_factory):
    out = tmp_path_factory.mktemp("ph") / "p.nii.gz"
    r = run("phantom", "--out", out, "--voxel", "2", "--json")
    assert r.returncode == 0, r.stderr
    files = json.loads(r.stdout)["files"]
    return out, {k: Path(v) for k, v in files.items()}


def test_phantom_writes_ct_and_plans_that_load_back(phantom_files):
    import nibabel as nib

    from engine.ct.io import load_ct
    from engine.ct.phantom import build_phantom

    out, files = phantom_files
    assert set(files) == {"ct", "plans", "left", "right", "marker"} and all(p.exists() for p in files.values())
    vol, plans = build_phantom(2.0)
    img = nib.load(str(out))
    assert np.array_equal(np.asarray(img.dataobj), vol.hu)
    ras_to_lps = np.diag([-1.0, -1.0, 1.0, 1.0])
    assert np.allclose(ras_to_lps @ img.affine, vol.affine, atol=1e-4)
    back = load_ct(out)
    assert np.array_equal(back.hu, vol.hu) and np.allclose(back.affine, vol.affine, atol=1e-4)
    written = json.loads(files["plans"].read_text())
    for side in ("left", "right"):
        assert np.allclose(written[side]["entry"], plans[side]["entry"])
        assert written[side]["clearance_mm"] > 0
    mk = json.loads(files["left"].read_text())
    assert mk["markups"][0]["type"] == "Line" and mk["markups"][0]["coordinateSystem"] == "LPS"


def test_the_phantom_registers_to_its_reference_frame_with_register_markers(phantom_files, tmp_path):
    """As the demo does when the CT loads: the written CT and its marker.json give the pose the
    frame was drawn at (engine.ct.phantom.REFERENCE_FRAME_POSE)."""
    from engine.ct.phantom import REFERENCE_FRAME_POSE
    from engine.geometry import RigidTransform, pose_distance

    out, files = phantom_files
    r = run("register-markers", "--ct", out, "--marker", files["marker"], "--out", tmp_path / "REG.yaml", "--json")
    assert r.returncode == 0, r.stderr
    reg = json.loads(r.stdout)
    mm, deg = pose_distance(RigidTransform(np.asarray(reg["T_P_Pre"])), REFERENCE_FRAME_POSE.inverse())
    assert mm < 0.1 and deg < 0.05 and reg["fre_mm"] < 0.1 and len(reg["spheres"]) == 4


def test_phantom_bad_output_name_is_exit_2(tmp_path):
    assert "--out" in one_error_line(run("phantom", "--out", tmp_path / "ct.png"))


def test_bad_ct_file_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "ct.nii.gz"
    bad.write_bytes(b"\x1f\x8b\x08garbage" * 10)
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"ct: {{path: {bad}}}\n")
    view = tmp_path / "v.json"
    view.write_text(json.dumps({"K": [[1000, 0, 63.5], [0, 1000, 63.5], [0, 0, 1]], "width": 128,
                                "height": 128, "T_pre_source": np.eye(4).tolist()}))
    line = one_error_line(run("drr", "--ct", bad, "--view", view, "--out", tmp_path / "x.png"))
    assert str(bad) in line


def test_console_opens_on_the_demo_and_shows_the_bone(tmp_path, demo_config):
    """The README's run command, headless: the window opens, loads the phantom, renders it."""
    import cv2

    shot = tmp_path / "console.png"
    cfg = demo_config(tmp_path / "demo.yaml", **{"ct.phantom_voxel_mm": 2.0, "session.min_free_gb": 0.0,
                                                 "session.folder": str(tmp_path / "sessions")})
    r = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1600x1000x24", sys.executable,
                        str(ROOT / "main.py"), "--config", str(cfg), "--screenshot", str(shot)],
                       capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr[-2000:]
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[0] > 500 and img.shape[1] > 800
    bone = (img.min(axis=2) > 150).mean()           # light bone on the dark theme
    assert 0.01 < bone < 0.6


def test_console_without_a_display_is_one_line_exit_2():
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM")}
    r = subprocess.run([sys.executable, str(ROOT / "main.py")], capture_output=True, text=True,
                       timeout=60, env=env)
    assert "no display" in one_error_line(r)


def test_negative_seed_is_usage_error(tmp_path):
    assert "integer >= 0" in one_error_line(run("autopilot", "--headless", "--out", tmp_path / "a",
                                                "--seed", "-1"))


def test_crash_logs_are_owner_only(tmp_path, monkeypatch):
    import importlib.util
    import stat

    spec = importlib.util.spec_from_file_location("xg_main", ROOT / "main.py")
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    monkeypatch.setattr(m.tempfile, "gettempdir", lambda: str(tmp_path))
    p1 = m._log_unexpected(RuntimeError("boom"))
    p2 = m._log_unexpected(RuntimeError("boom again"))
    assert p1 != p2 and "boom" in p1.read_text()
    assert stat.S_IMODE(p1.stat().st_mode) == 0o600 and stat.S_IMODE(p1.parent.stat().st_mode) == 0o700
