"""calibrate-carm, calibrate-pivot and register-markers as a user runs them: the JSON contract,
a file the config loads, and bad input as one ``error:`` line with exit code 2."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
import main  # noqa: E402


def run(*args):
    return subprocess.run([sys.executable, str(ROOT / "main.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)


def in_process(capsys, *args):
    rc = main.main([str(a) for a in args])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith("error: ") and "Traceback" not in err[0], err
    return err[0]


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    from engine.calibration.synthetic import make_calibration, write_shots_dir

    cal = make_calibration(6, image_px=192, seed=21, noise_mm=0.15, noise_deg=0.05)
    return write_shots_dir(tmp_path_factory.mktemp("shots") / "shots", cal), cal


@pytest.fixture(scope="module")
def poses(tmp_path_factory):
    from engine.calibration.synthetic_tool import pivot_poses, spin_poses

    d = tmp_path_factory.mktemp("poses")
    good = {"T_S_T": [p.to_list() for p in pivot_poses(40, noise_mm=0.2, seed=1)],
            "spin": [p.to_list() for p in spin_poses(20, seed=2)],
            "check": {"divot_mm": [100.0, -50.0, 900.0],
                      "T_S_T": [p.to_list() for p in pivot_poses(10, cone_deg=5, seed=3)]}}
    (d / "good.json").write_text(json.dumps(good))
    small = {"T_S_T": [p.to_list() for p in pivot_poses(30, cone_deg=3, spin_range_deg=3, seed=4)]}
    (d / "small.json").write_text(json.dumps(small))
    return d


@pytest.fixture(scope="module")
def ct_files(tmp_path_factory):
    from engine.calibration.marker_ct import PATIENT_MARKER, add_reference_frame, default_frame_pose
    from engine.ct.io import save_nifti
    from engine.ct.volume import Volume

    d = tmp_path_factory.mktemp("ct")
    aff = np.diag([1.0, 1.0, 1.5, 1.0])
    aff[:3, 3] = (0.0, 120.0, 25.0)
    hu = np.full((131, 31, 64), -1000, np.int16)
    hu[:, :8] = 40                                     # some tissue: a CT, without the frame
    empty = Volume(hu, aff)
    save_nifti(add_reference_frame(empty, default_frame_pose()), d / "ct.nii.gz")
    save_nifti(empty, d / "empty.nii.gz")
    (d / "marker.json").write_text(json.dumps(PATIENT_MARKER))
    return d


def test_calibrate_carm_writes_a_source_file_the_config_loads(shots, tmp_path, check_schema):
    from engine.config import load_config
    from engine.geometry import pose_distance

    folder, cal = shots
    r = run("calibrate-carm", "--shots", folder, "--out", tmp_path / "SOURCE.yaml", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    check_schema(out, "calibrate-carm")
    assert out["shots_used"] == 6 and all(s["used"] for s in out["shots"])
    (tmp_path / "c.yaml").write_text("carm: {calibration_file: SOURCE.yaml}\n")
    cfg = load_config(tmp_path / "c.yaml")
    assert pose_distance(cfg.carm.T_C_Source, cal.T_C_Source)[0] < 1.5
    assert cfg.calibrations[0].record["shots_used"] == 6


def test_calibrate_pivot_and_register_markers_json(poses, ct_files, tmp_path, check_schema):
    r = run("calibrate-pivot", "--poses", poses / "good.json", "--out", tmp_path / "TOOL.yaml", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    check_schema(out, "calibrate-pivot")
    assert np.linalg.norm(np.subtract(out["tip_mm"], [30.0, 5.0, 250.0])) < 0.5
    assert out["check"]["error_mm"] < 0.5 and abs(out["n_tool"][2] - 1) < 1e-3
    r = run("register-markers", "--ct", ct_files / "ct.nii.gz", "--marker", ct_files / "marker.json",
            "--out", tmp_path / "REG.yaml", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    check_schema(out, "register")
    assert out["method"] == "markers" and out["fre_mm"] < 0.2 and len(out["spheres"]) == 4
    assert "state: known" in (tmp_path / "REG.yaml").read_text()


def test_bad_input_is_one_line_and_exit_2(shots, poses, ct_files, tmp_path, capsys):
    folder, _ = shots
    out = tmp_path / "X.yaml"
    assert "not a folder" in in_process(capsys, "calibrate-carm", "--shots", tmp_path / "nope", "--out", out)
    assert "must end with" in in_process(capsys, "calibrate-carm", "--shots", folder, "--out", tmp_path / "x.txt")
    few = tmp_path / "few"
    few.mkdir()
    for f in ["phantom.json", "01.png", "01.json", "02.png", "02.json"]:
        (few / f).write_bytes((folder / f).read_bytes())
    assert "at least 3 needed" in in_process(capsys, "calibrate-carm", "--shots", few, "--out", out)
    (few / "phantom.json").write_text('{"K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "spheres_mm": [[0, 0, 0]]}')
    assert "sphere_diameter_mm" in in_process(capsys, "calibrate-carm", "--shots", few, "--out", out)
    line = in_process(capsys, "calibrate-pivot", "--poses", poses / "small.json", "--out", out)
    assert "at least 15 deg needed" in line
    (tmp_path / "bad.json").write_text("{not json")
    assert "not valid JSON" in in_process(capsys, "calibrate-pivot", "--poses", tmp_path / "bad.json", "--out", out)
    line = in_process(capsys, "register-markers", "--ct", ct_files / "empty.nii.gz",
                      "--marker", ct_files / "marker.json", "--out", out)
    assert "0 sphere(s) of the frame found" in line
    assert "not valid JSON" in in_process(capsys, "register-markers", "--ct", ct_files / "ct.nii.gz",
                                          "--marker", tmp_path / "bad.json", "--out", out)
    assert not out.exists()
