"""Config: the demo file parses; bad files give one line naming file, key and problem."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from engine.config import Config, load_config, parse_config
from engine.configschema import ConfigError

ROOT = Path(__file__).resolve().parents[2]
DEFAULT = ROOT / "config" / "default.yaml"


def test_default_config_parses_with_demo_values():
    cfg = load_config(DEFAULT)
    assert isinstance(cfg, Config)
    assert cfg.carm.sdd_mm == 1020.0 and cfg.carm.detector_px == 1536
    assert abs(cfg.carm.detector_mm - 297.984) < 1e-9          # 1536 x 0.194 mm
    assert cfg.registration.state == "markers" and cfg.registration.marker_file is None   # the built-in frame
    # the inline T_P_Pre (for state known) is where the phantom's frame is: sphere 0 at LPS (58, 135, 46)
    assert np.allclose(cfg.registration.T_P_Pre @ np.array([58.0, 135.0, 46.0]), 0.0)
    assert np.allclose(cfg.registration.T_P_Pre.matrix[:3, :3], [[0, 1, 0], [1, 0, 0], [0, 0, -1]])
    assert cfg.tracking.source == "sim" and cfg.markers.carm == "CarmToTracker"
    assert len(cfg.sha256) == 64 and cfg.ct.allow_non_ct is False
    a = cfg.assessment                  # DESIGN.md "assess": HU >= 150, 2 mm wall, 60/90 mm
    assert (a.bone_hu, a.cortex_mm, a.exclude_mm, a.lengths_mm) == (150.0, 2.0, 20.0, [60.0, 90.0])
    assert (a.planned_screw_diameter_mm, a.tight_margin_mm, a.planned_screw_length_mm) == (7.5, 1.0, 90.0)
    g = cfg.guidance                    # the demo phantom's inlet; 1 deg / 5 mm reached; the sim's base
    assert (g.inlet_tilt_deg, g.tolerance_deg, g.tolerance_mm, g.T_S_Base) == (22.5, 1.0, 5.0, None)


def test_intrinsics_match_hand_computed_numbers_and_the_detector_geometry():
    cfg = load_config(DEFAULT)
    # Full detector: f = 1020 mm / 0.194 mm = 5257.732 px, centre (1536 - 1) / 2 = 767.5.
    K = cfg.carm.K()
    assert K[0, 0] == pytest.approx(5257.732, abs=1e-3) and K[1, 1] == K[0, 0]
    assert (K[0, 2], K[1, 2]) == (767.5, 767.5) and K[0, 1] == 0 and list(K[2]) == [0, 0, 1]
    # A 256 px preview of the same detector: pixels of 297.984 / 256 = 1.164 mm, so
    # f = 1020 / 1.164 = 876.289 px, centre 127.5.
    K = cfg.carm.K(256)
    assert K[0, 0] == pytest.approx(876.289, abs=1e-3) and (K[0, 2], K[1, 2]) == (127.5, 127.5)
    # Physical check: a point on the detector plane (z = SDD = 1020 mm) 116.4 mm right of and
    # 58.2 mm above the principal point is 100 px right and 50 px up: (227.5, 77.5).
    x = K @ np.array([116.4, -58.2, 1020.0])
    assert x[:2] / x[2] == pytest.approx([227.5, 77.5], abs=1e-9)


def write(tmp_path, text, name="c.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, key, words", [
    ("carm: {sdd_mm: fast}", "carm.sdd_mm", "must be a number"),
    ("carm: {sdd_mm: -5}", "carm.sdd_mm", ">= 100"),
    ("carm: {detector_px: 12.5}", "carm.detector_px", "integer"),
    ("carm: {sdd_mmm: 1000}", "carm.sdd_mmm", "did you mean 'sdd_mm'"),
    ("drr: {backend: cuda}", "drr.backend", "one of"),
    ("drr: {mode: polly}", "drr.mode", "did you mean 'poly'"),
    ("drr: {step_mm: .nan}", "drr.step_mm", "finite"),
    ("drr: {air_threshold_hu: 300, bone_threshold_hu: 200}", "drr.bone_threshold_hu", "above"),
    ("trackng: {}", "trackng", "did you mean 'tracking'"),
    ("tracking: {source: usb}", "tracking.source", "igtl://"),
    ("tool: {n_tool: [0, 0, 2]}", "tool.n_tool", "unit"),
    ("tool: {tip_mm: [0, 0]}", "tool.tip_mm", "3 numbers"),
    ("registration: {state: known}", "registration.T_P_Pre", "required"),
    ("registration: {state: known, T_P_Pre: [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}",
     "registration.T_P_Pre", "rigid"),
    ("registration: {state: register}", "registration.state", "one of"),
    ("registration: {state: known, T_P_Pre: [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]], marker_file: m.json}",
     "registration.marker_file", "only used with state 'markers'"),
    ("registration: {state: markers, marker_file: missing.json}", "registration.marker_file", "not found"),
    ("carm: {T_C_Source: [[1,0,0],[0,1,0],[0,0,1]]}", "carm.T_C_Source", "shape"),
    ("carm: 5", "carm", "mapping"),
    ("display: {rotate_deg: 45}", "display.rotate_deg", "one of"),
    ("session: {share_bilateral_views: yes please}", "session.share_bilateral_views", "true or false"),
    ("carm: {source_to_isocenter_mm: 1500}", "carm.source_to_isocenter_mm", "smaller"),
    ("assessment: {step_mm: 0.5}", "assessment.step_mm", "<= 0.25"),
    ("assessment: {lengths_mm: [15, 90]}", "assessment.lengths_mm", "not longer than exclude_mm"),
    ("assessment: {lengths_mm: []}", "assessment.lengths_mm", "at least one"),
    ("assessment: {component_fraction: 0}", "assessment.component_fraction", "> 0"),
    ("assessment: {closing_mm: -1}", "assessment.closing_mm", ">= 0"),
    ("assessment: {planned_screw_length_mm: 80}", "assessment.planned_screw_length_mm", "not one of lengths_mm"),
    ("assessment: {planned_screw_diameter_mm: 0}", "assessment.planned_screw_diameter_mm", ">= 1"),
    ("guidance: {tolerance_deg: 0}", "guidance.tolerance_deg", ">= 0.01"),
    ("guidance: {superior_pre: [0, 1, 0]}", "guidance.superior_pre", "perpendicular"),
    ("guidance: {posterior_pre: [0, 0, 0]}", "guidance.posterior_pre", "non-zero"),
    ("registration_xray: {levels: []}", "registration_xray.levels", "at least one"),
    ("registration_xray: {levels: [{optimiser: cma}]}", "registration_xray.levels[0].optimiser",
     "did you mean 'cmaes'"),
    ("registration_xray: {levels: [{size_px: 8}]}", "registration_xray.levels[0].size_px", ">= 16"),
    ("registration_xray: {min_similarity: 1.5}", "registration_xray.min_similarity", "<= 1"),
    ("registration_xray: {seed: -1}", "registration_xray.seed", ">= 0"),
])
def test_bad_values_name_file_key_and_problem(tmp_path, text, key, words):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    err = ei.value
    assert err.key == key
    assert words in err.message
    assert str(p) in str(err) and "\n" not in str(err)


def test_default_yaml_states_the_registration_xray_defaults():
    """config/default.yaml spells out every registration_xray setting; they must be the
    typed defaults, so a config without the section behaves as the demo does."""
    assert load_config(DEFAULT).registration_xray == Config().registration_xray


def test_missing_required_key_in_list_item(tmp_path):
    # a section whose dataclass has a required field: the registration matrix when known
    with pytest.raises(ConfigError, match="required"):
        parse_config({"registration": {"state": "known"}}, "x.yaml")


def test_syntax_error_names_the_line(tmp_path):
    p = write(tmp_path, "carm:\n  sdd_mm: [1, 2\n")
    with pytest.raises(ConfigError, match="line"):
        load_config(p)


def test_unreadable_and_non_mapping_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.yaml")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(write(tmp_path, "- a\n- b\n"))
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match="UTF-8"):
        load_config(tmp_path / "bin.yaml")


def test_empty_file_gives_defaults(tmp_path):
    cfg = load_config(write(tmp_path, ""))
    assert cfg.carm.sdd_mm == 1020.0 and cfg.registration.state == "unknown"


def test_paths_resolve_relative_to_the_config_file(tmp_path):
    (tmp_path / "scans").mkdir()
    (tmp_path / "scans" / "ct.nii.gz").write_bytes(b"x")
    cfg = load_config(write(tmp_path, "ct: {path: scans/ct.nii.gz}"))
    assert cfg.resolve(cfg.ct.path) == tmp_path / "scans" / "ct.nii.gz"


def test_input_files_the_config_names_must_exist(tmp_path):
    with pytest.raises(ConfigError) as ei:
        load_config(write(tmp_path, "ct: {path: scans/none.nii.gz}"))
    assert ei.value.key == "ct.path" and str(tmp_path / "scans" / "none.nii.gz") in ei.value.message
    with pytest.raises(ConfigError) as ei:
        load_config(write(tmp_path, 'tracking: {source: "replay:rec.jsonl"}'))
    assert ei.value.key == "tracking.source" and "not found" in ei.value.message
    (tmp_path / "rec.jsonl").write_text("{}\n")                 # present: accepted
    assert load_config(write(tmp_path, 'tracking: {source: "replay:rec.jsonl"}')).tracking.source


def test_a_key_given_twice_is_refused_not_silently_overridden(tmp_path):
    with pytest.raises(ConfigError, match="line 3: duplicate key 'carm'"):
        load_config(write(tmp_path, "carm: {sdd_mm: 1020}\ndrr: {mode: mono}\ncarm: {sdd_mm: 900}\n"))
    with pytest.raises(ConfigError, match="duplicate key 'step_mm'"):
        load_config(write(tmp_path, "drr:\n  step_mm: 1.0\n  step_mm: 0.5\n"))
    # YAML merge keys still work: an explicit key overrides the merged one, as YAML defines
    cfg = load_config(write(tmp_path, "drr:\n  <<: {step_mm: 2.0, mode: mono}\n  step_mm: 0.5\n"))
    assert (cfg.drr.step_mm, cfg.drr.mode) == (0.5, "mono")


def test_cli_bad_config_is_one_line_exit_2(tmp_path):
    p = write(tmp_path, "drr: {step_mm: 0}")
    r = subprocess.run([sys.executable, str(ROOT / "main.py"), "--config", str(p)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "drr.step_mm" in lines[0]
    assert "Traceback" not in r.stderr
