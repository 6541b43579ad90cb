"""The autopilot's set-up: its comparisons with the simulated truth (known answers), the text
it prints, the calibration files it writes, and the ``--skip-setup`` wiring."""

import argparse
import dataclasses

import numpy as np
import pytest

from engine.autopilot.calibration_truth import (carm_truth, corridor_points, format_setup, registration_truth,
                                                tool_truth)
from engine.geometry import RigidTransform, rotation_about
from engine.tracking.sim_or import SimOR


def test_carm_truth_known_answers(cfg, clock):
    sim = SimOR(cfg, clock=clock)
    true = sim.true_T_C_Source()
    perfect = carm_truth(sim, true, cfg.carm, cfg.xray.calibration_error_mm)["calibrated"]
    assert perfect["distance_mm"] == 0.0 and perfect["reprojection_detector_mm"] == 0.0
    nominal = carm_truth(sim, true, cfg.carm, 1.7)["nominal"]
    assert nominal["reprojection_detector_mm"] == pytest.approx(1.7, abs=1e-4)   # by construction
    assert nominal["reprojection_mm_iso"] == pytest.approx(1.7 * 600 / 1020, abs=1e-4)
    # 1 mm across the beam at the source: the isocentre's image moves 1 mm x SDD / SID
    shifted = true @ RigidTransform.from_translation([1.0, 0.0, 0.0])
    e = carm_truth(sim, shifted, cfg.carm, 1.7)["calibrated"]
    assert e["distance_mm"] == pytest.approx(1.0) and e["reprojection_detector_mm"] == pytest.approx(1020 / 600, rel=1e-6)


def test_tool_and_registration_truth_known_answers(cfg, clock):
    sim = SimOR(cfg, clock=clock)
    t = tool_truth(sim, sim.tool_tip + [0.3, 0.4, 0.0], rotation_about([1, 0, 0], 2.0) @ sim.tool_axis)
    assert t["tip_error_mm"] == pytest.approx(0.5) and t["axis_error_deg"] == pytest.approx(2.0, abs=1e-6)
    plans = {"left": {"entry": [0, 0, 0], "target": [100, 0, 0]}}
    assert len(corridor_points(plans)) == 21
    off = RigidTransform.from_translation([0.0, 0.2, 0.0]) @ sim.T_P_Pre_true
    r = registration_truth(sim, off, plans)
    assert r["corridor_tre_max_mm"] == pytest.approx(0.2) and r["angle_deg"] == pytest.approx(0.0, abs=1e-9)
    # a turn of 0.1 deg about the plan's entry: the target 100 mm away moves 100 x 0.1 deg in rad
    turn = RigidTransform.from_rt(rotation_about([0, 0, 1], 0.1), [0.0, 0.0, 0.0])
    r = registration_truth(sim, sim.T_P_Pre_true @ turn, plans)
    assert r["corridor_tre_max_mm"] == pytest.approx(100 * np.radians(0.1), abs=1e-4)   # rounded to 0.1 µm


def _setup():
    truth = {"distance_mm": 0.1, "angle_deg": 0.01, "reprojection_detector_mm": 0.06, "reprojection_mm_iso": 0.03}
    return {"carm": {"T_C_Source": np.eye(4).tolist(), "rms_px": 0.2, "rms_mm_iso": 0.08, "shots_used": 9,
                     "exposures": 9, "image_px": 384,
                     "truth": {"calibrated": truth, "nominal": {**truth, "reprojection_detector_mm": 1.7}}},
            "tool": {"tip_mm": [0.0, 0.0, 250.1], "n_tool": [0.0, 0.0, 1.0], "pivot_rms_mm": 0.24, "pivot_poses": 60,
                     "pivot_spread_deg": 70.0, "spin_rms_deg": 0.03, "check_error_mm": 0.09,
                     "truth": {"tip_error_mm": 0.1, "axis_error_deg": 0.02}},
            "registration": {"method": "markers", "made": "when the CT loaded", "fre_mm": 0.04,
                             "marker_sha256": "ab" * 32, "T_P_Pre": np.eye(4).tolist(),
                             "truth": {"corridor_tre_max_mm": 0.04, "distance_mm": 0.03, "angle_deg": 0.005}}}


def test_the_set_up_text():
    text = format_setup(_setup())
    assert "9 of 9 calibration shots" in text and "(the configured T_C_Source: 1.70 mm)" in text
    assert "pivot RMS 0.24 mm" in text and "FRE 0.040 mm" in text


def test_skip_setup_reaches_the_run(monkeypatch, cfg, tmp_path):
    from engine.autopilot import runner
    from engine.cli import autopilot_cmd

    seen = {}

    def fake_run(c, out, sides, seed, calibrate=True):
        seen["calibrate"] = calibrate
        return runner.AutopilotResult({"schema": "report/1"}, {"setup": None, "simulated_s": 1.0, "wall_s": 1.0}, None)

    monkeypatch.setattr(runner, "run_headless", fake_run)
    monkeypatch.setattr("engine.report.format_text", lambda report: "")
    p = argparse.ArgumentParser()
    autopilot_cmd.add_arguments(p)
    for flag, want in ((["--skip-setup"], False), ([], True)):
        args = p.parse_args(["--out", str(tmp_path / f"o{want}"), "--headless", *flag])
        args.cfg = dataclasses.replace(cfg)
        assert autopilot_cmd.run(args) == 0 and seen["calibrate"] is want


def test_a_ct_without_the_frame_is_refused_before_anything_is_written(cfg, tmp_path):
    import json

    from engine.autopilot.runner import AutopilotSetupError, prepare
    from engine.ct.io import save_nifti
    from engine.ct.phantom import ground_truth_plans
    from engine.ct.phantom_build import assemble
    from engine.ct.volume import Volume

    hu, aff = assemble(4.0)                                   # the anatomy without the frame
    save_nifti(Volume(hu, aff), tmp_path / "ct.nii.gz")
    (tmp_path / "ct.plans.json").write_text(json.dumps(ground_truth_plans()))
    c = dataclasses.replace(cfg, ct=dataclasses.replace(cfg.ct, path=str(tmp_path / "ct.nii.gz")))
    with pytest.raises(AutopilotSetupError, match="needs a registered CT: register-markers: 0 sphere"):
        prepare(c, tmp_path / "out", ("left",))
    assert not (tmp_path / "out").exists()
