"""SOURCE.yaml / TOOL.yaml / REG.yaml: written atomically, read back, loaded through the config
(values replace the inline ones, files recorded for the session), bad files named by key."""

import numpy as np
import pytest

from engine.calibration.files import read_calibration_file, write_calibration_file
from engine.config import ImageTransform, load_config
from engine.configschema import ConfigError
from engine.geometry import RigidTransform, intrinsics, scale_intrinsics
from engine.xray.source import detector_K

T = RigidTransform.from_axis_angle([0, 1, 0], 12.0, t=[100.0, -5.0, -880.0])
RECORD = {"date_utc": "2026-12-15T10:00:00.000Z", "method": "test", "rms_px": 0.4}


def write(tmp_path, name, section, values, record=RECORD):
    return write_calibration_file(tmp_path / name, section, values, record, what="test", command="test")


def config(tmp_path, text):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return load_config(p)


def test_source_file_replaces_T_C_Source_and_K(tmp_path):
    K_det = intrinsics(5300.0, 770.0, 760.0)
    path = write(tmp_path, "SOURCE.yaml", "carm", {"T_C_Source": T, "K_detector": K_det})
    values, record, sha = read_calibration_file(path, "carm")
    assert np.allclose(values.T_C_Source.matrix, T.matrix) and record["rms_px"] == 0.4 and len(sha) == 64
    assert not list(tmp_path.glob(".*tmp*"))                       # nothing half-written left
    cfg = config(tmp_path, "carm: {calibration_file: SOURCE.yaml, T_C_Source: "
                           "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}\n")
    assert np.allclose(cfg.carm.T_C_Source.matrix, T.matrix)
    assert np.allclose(cfg.carm.K(768), scale_intrinsics(K_det, 768 / 1536))
    assert np.allclose(detector_K(cfg.carm, (768, 768), ImageTransform()), cfg.carm.K(768))
    assert cfg.calibration_paths == [str(path)] and cfg.calibrations[0].sha256 == sha


def test_tool_file_without_axis_keeps_the_configured_axis_and_reg_file_sets_the_registration(tmp_path):
    write(tmp_path, "TOOL.yaml", "tool", {"tip_mm": [1.0, 2.0, 250.0]})
    write(tmp_path, "REG.yaml", "registration", {"state": "known", "T_P_Pre": T})
    cfg = config(tmp_path, "tool: {calibration_file: TOOL.yaml, n_tool: [0, 1, 0]}\n"
                           "registration: {state: unknown, file: REG.yaml}\n")
    assert cfg.tool.tip_mm == (1.0, 2.0, 250.0) and cfg.tool.n_tool == (0.0, 1.0, 0.0)
    assert cfg.registration.state == "known" and np.allclose(cfg.registration.T_P_Pre.matrix, T.matrix)
    assert [c.section for c in cfg.calibrations] == ["tool", "registration"]


@pytest.mark.parametrize("text, key, words", [
    ("tool:\n  tip_mm: [0, 0, 1]\n  record: {date_utc: x, method: y}\n", "", "exactly one section 'carm'"),
    ("carm:\n  T_C_Source: [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n  record: {date_utc: x, method: y}\n",
     "carm.T_C_Source", "rigid"),
    ("carm:\n  T_C_Source: [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n", "carm.record", "date_utc"),
    ("carm:\n  T_C_Source: [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n  K_detector: [[-5,0,1],[0,5,1],[0,0,1]]\n"
     "  record: {date_utc: x, method: y}\n", "carm.K_detector", "positive"),
    ("carm: [1, 2\n", "", "line"),
])
def test_bad_calibration_files_name_file_key_and_problem(tmp_path, text, key, words):
    (tmp_path / "SOURCE.yaml").write_text(text)
    with pytest.raises(ConfigError) as ei:
        config(tmp_path, "carm: {calibration_file: SOURCE.yaml}\n")
    assert ei.value.key == key and words in ei.value.message
    assert str(tmp_path / "SOURCE.yaml") in str(ei.value) and "\n" not in str(ei.value)


def test_a_missing_calibration_file_names_the_config_key(tmp_path):
    with pytest.raises(ConfigError) as ei:
        config(tmp_path, "carm: {calibration_file: nope.yaml}\n")
    assert ei.value.key == "carm.calibration_file" and "not found" in ei.value.message
    with pytest.raises(ConfigError, match="unknown key"):
        config(tmp_path, "calibrations: []\n")
