"""`record` against peers that behave like a real OR: a PLUS-like OpenIGTLink tracker whose
clock is an hour ahead, and a C-arm that exports 2x2-binned XA files a second after each
exposure, in two pieces, while it turns between holds. Every file must become a shot with
the pose of its exposure, K from the file, and the image in the detector frame."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from engine.config import load_config
from engine.geometry import RigidTransform, project, rotation_angles_deg
from peers.carm_export import DicomCArm
from peers.or_truth import ORTruth
from peers.plus_server import PlusLikeServer

ROOT = Path(__file__).resolve().parents[2]


def write_config(tmp_path, port, folder, **extra) -> Path:
    data = yaml.safe_load((ROOT / "config" / "default.yaml").read_text())
    data["tracking"]["source"] = f"igtl://127.0.0.1:{port}"
    data["xray"].update(source="dicom", latency_s=1.0)
    data["xray"]["dicom"].update(folder=str(folder), settle_s=0.4, scan_interval_s=0.05)
    data["ct"].update(phantom_voxel_mm=4.0)
    data["drr"].update(preview_px=64)
    data["session"].update(min_free_gb=0.0)
    for section, values in extra.items():
        data[section].update(values)
    path = tmp_path / "lab.yaml"
    path.write_text(yaml.safe_dump(data))
    cfg = load_config(path)                              # the edits took (not silently ignored)
    assert cfg.tracking.source.endswith(str(port)) and cfg.xray.source == "dicom" and cfg.xray.latency_s == 1.0
    return path


def start_record(cfg_path, out, seconds):
    p = subprocess.Popen([sys.executable, str(ROOT / "main.py"), "--config", str(cfg_path), "record",
                          "--seconds", str(seconds), "--out", str(out), "--json"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                         env={**os.environ, "PYTHONUNBUFFERED": "1"})
    line = p.stderr.readline()                           # "recording for ..." once the sources run
    assert line.startswith("recording"), line + p.stderr.read()
    return p, time.monotonic()


def dots(image) -> np.ndarray:
    """Centroids (u, v) of the bright blobs (the fiducials' shadows, attenuation up)."""
    img = image.astype(np.float64)
    mask = (img > img.min() + 0.5 * (img.max() - img.min())).astype(np.uint8)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask)
    out = []
    for i in range(1, n):
        vs, us = np.nonzero(labels == i)
        w = img[vs, us] - np.median(img)
        out.append([(us * w).sum() / w.sum(), (vs * w).sum() / w.sum()])
    return np.array(out)


@pytest.mark.parametrize("mode", ["TRANSFORM"])
def test_record_real_tracker_and_dicom_on_one_clock(tmp_path, mode):
    cfg0 = load_config(ROOT / "config" / "default.yaml")
    folder = tmp_path / "export"
    folder.mkdir()
    truth = ORTruth(cfg0.carm.T_C_Source, t0=0.0, hold_s=1.6, move_s=0.6, step_deg=12.0)
    plus = PlusLikeServer(truth, {"carm": cfg0.markers.carm, "patient": cfg0.markers.patient,
                                  "tool": cfg0.markers.tool}, mode=mode).start()
    try:
        cfg_path = write_config(tmp_path, plus.port, folder)
        proc, t_ready = start_record(cfg_path, tmp_path / "session", seconds=11.0)
        truth.t0 = t_ready                                # the C-arm's schedule starts now
        times = [truth.hold_middle(i) for i in range(4)]
        carm = DicomCArm(truth, folder, times).start()
        carm.join(20)
        out, err = proc.communicate(timeout=60)
    finally:
        plus.stop()
    assert proc.returncode == 0, err
    doc = json.loads(out)
    assert doc["schema"] == "record/1" and len(carm.exposures) == 4
    assert len(doc["shots"]) == 4, (doc["shots"], doc["xray"])          # every file is a shot
    assert doc["clock"]["timestamps"] == "sender"
    assert doc["clock"]["offset_s"] == pytest.approx(time.monotonic() - time.time() - 3600.0, abs=0.05)
    assert set(doc["unknown_devices"]) == {"ReferenceToTracker", "StylusTipToStylus"}
    assert "Test^Phantom" not in out and "PHANTOM-0001" not in out          # identity stays in the folder
    f_true = carm.K[0, 0]
    worst = {"mm": 0.0, "deg": 0.0, "K": 0.0, "px": 0.0}
    for (t_exp, _), shot in zip(carm.exposures, doc["shots"]):
        assert shot["flags"] == [], shot                                   # not moved, not stale
        K = np.array(shot["K"])
        assert abs(K[0, 0] / f_true - 1) <= 0.005 and abs(K[1, 1] / f_true - 1) <= 0.005   # K from the file
        T = RigidTransform(np.array(shot["T_P_source"]))
        T_true = truth.T_P_source(t_exp)
        mm, deg = np.linalg.norm(T.t - T_true.t), float(rotation_angles_deg(T.R, T_true.R[None])[0])
        assert mm <= 0.5 and deg <= 0.1                                    # the pose of its exposure
        img = cv2.imread(shot["image"], cv2.IMREAD_UNCHANGED)
        assert img.shape == (shot["height"], shot["width"]) == (768, 768)
        seen = dots(img)
        expect, ok = project(K, T, truth.fiducials_P())
        assert ok.all() and len(seen) == len(expect)
        d = np.linalg.norm(seen[:, None] - expect[None], axis=2).min(axis=1)
        assert d.max() <= 1.0, d                                           # each dot on its pixel
        worst = {"mm": max(worst["mm"], mm), "deg": max(worst["deg"], deg),
                 "K": max(worst["K"], abs(K[0, 0] / f_true - 1)), "px": max(worst["px"], float(d.max()))}
    print(f"record vs truth, worst of {len(doc['shots'])} shots: {worst['mm']:.3f} mm, {worst['deg']:.4f} deg, "
          f"K {100 * worst['K']:.3f} %, dots {worst['px']:.3f} px; clock offset {doc['clock']['offset_s']:.3f} s, "
          f"jitter {doc['clock']['jitter_ms']} ms")
    # the journal has every shot; the patient identity is in the session folder only
    assert json.loads((tmp_path / "session" / "patient.json").read_text())["id"] == "PHANTOM-0001"


def test_record_sigterm_closes_the_session(tmp_path):
    cfg0 = load_config(ROOT / "config" / "default.yaml")
    folder = tmp_path / "export"
    folder.mkdir()
    truth = ORTruth(cfg0.carm.T_C_Source, t0=time.monotonic())
    plus = PlusLikeServer(truth, {"carm": cfg0.markers.carm, "patient": cfg0.markers.patient,
                                  "tool": cfg0.markers.tool}, mode="TDATA").start()
    try:
        proc, _ = start_record(write_config(tmp_path, plus.port, folder), tmp_path / "s", seconds=600)
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        plus.stop()
    assert proc.returncode == 0, err
    doc = json.loads(out)
    assert doc["interrupted"] and doc["seconds"] < 60
    for name in (cfg0.markers.carm, cfg0.markers.patient):              # TDATA: several tools per message
        assert doc["markers"][name]["received"] > 10 and doc["markers"][name]["rejected"] == 0
    journal = (tmp_path / "s" / "journal.jsonl").read_text().splitlines()
    assert json.loads(journal[-1])["type"] == "closed"


def test_record_refuses_a_missing_export_folder_in_one_line(tmp_path):
    cfg_path = write_config(tmp_path, 1, tmp_path / "nowhere")
    r = subprocess.run([sys.executable, str(ROOT / "main.py"), "--config", str(cfg_path), "record",
                        "--seconds", "1", "--out", str(tmp_path / "s")], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and r.stderr.startswith("error:")
    assert "not a folder" in r.stderr and not (tmp_path / "s").exists()
