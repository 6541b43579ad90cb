"""The set-up wizards fed by a running simulated OR: C-arm shots, cannula pivot/spin/check,
the registration — nothing in use until accepted, then in use, saved and journaled."""

import dataclasses
import time

import numpy as np
import pytest

from engine.autopilot.headless import ManualClock
from engine.calibration.wizards import CArmWizard, PivotWizard, RegistrationWizard, setup_warnings
from engine.config import load_config
from engine.ct.source import load_configured_ct
from engine.stack import build_stack
from engine.tracking.carm_kinematics import CArmJoints

from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture
def stack(tmp_path):
    cfg = load_config(ROOT / "config" / "default.yaml")
    cfg = dataclasses.replace(
        cfg, ct=dataclasses.replace(cfg.ct, phantom_voxel_mm=2.0),
        session=dataclasses.replace(cfg.session, folder=str(tmp_path / "sessions"), min_free_gb=0.0),
        xray=dataclasses.replace(cfg.xray, image_px=384), drr=dataclasses.replace(cfg.drr, preview_px=64))
    clock = ManualClock()
    st = build_stack(cfg, tmp_path / "session", clock=clock, ct=load_configured_ct(cfg))
    st.start()
    st.clock = clock
    yield st
    st.stop()


def run(stack, seconds, step=0.05):
    for _ in range(int(round(seconds / step))):
        stack.clock.advance(step)
        assert stack.engine.wait_until_idle(10)
    assert stack.procedure.wait_until_idle(30)


def test_carm_wizard_fits_nine_shots_and_accepting_puts_it_in_use(stack):
    from engine.tracking.sim_lab import calibration_phantom

    before = stack.cfg.carm.T_C_Source.matrix.copy()
    stack.sim.place_calibration_phantom()
    wiz = CArmWizard(stack, calibration_phantom(), min_shots=6)
    try:
        for o in (-30.0, 0.0, 30.0):
            for a in (-20.0, 0.0, 20.0):
                stack.sim_or.set_carm(**dataclasses.asdict(CArmJoints(orbital=o + 1.3, angular=a - 0.7)))
                run(stack, 0.5)
                wiz.capture()
                run(stack, 0.3)
        st = wiz.state()
        assert st.phase == "fitted" and st.can_accept, st
        assert st.result["rms_px"] < 1.0 and st.result["shots_used"] >= 6
        # a shot the fit cannot use says why (here: a shadow cut by the field of view's edge)
        assert all(r["used"] or r["reason"] for r in st.rows) and len(st.rows) == 9
        assert np.allclose(stack.cfg.carm.T_C_Source.matrix, before)          # nothing used before Accept
        path = wiz.accept()
    finally:
        wiz.close()
    assert Path(path).is_file() and wiz.state().accepted == path
    assert not np.allclose(stack.cfg.carm.T_C_Source.matrix, before)          # in use now
    assert stack.session.calibrations or any(
        '"calibration"' in line for line in (Path(stack.session.folder) / "journal.jsonl").read_text().splitlines())
    # the calibration shots belong to no side
    assert all(e.side is None and e.purpose == "calibration" for e in stack.procedure.shots.values())


def test_pivot_wizard_refuses_too_little_rotation_then_fits_and_checks(stack):
    from engine.tracking.sim_lab import CALI_DIVOT_MM

    stack.sim.place_calibration_phantom()
    wiz = PivotWizard(stack, divot_mm=CALI_DIVOT_MM)
    rng = np.random.default_rng(2)
    try:
        wiz.collect("pivot")
        for _ in range(20):                                    # only a few degrees: refused with the spread
            stack.sim.pivot_cannula(float(rng.uniform(0, 4)), float(rng.uniform(0, 360)))
            run(stack, 0.1)
        wiz.collect(None)
        st = wiz.state()
        assert not st.can_accept and "15" in st.message, st.message
        wiz.redo()
        wiz.collect("pivot")
        for _ in range(60):
            stack.sim.pivot_cannula(float(25 * np.sqrt(rng.uniform())), float(rng.uniform(0, 360)),
                                    float(rng.uniform(-30, 30)))
            run(stack, 0.1)
        wiz.collect(None)
        wiz.collect("spin")
        for spin in np.linspace(-80, 80, 30):
            stack.sim.pivot_cannula(10.0, 40.0, float(spin))
            run(stack, 0.1)
        wiz.collect(None)
        wiz.collect("check")
        for _ in range(10):
            stack.sim.pivot_cannula(float(rng.uniform(0, 20)), float(rng.uniform(0, 360)))
            run(stack, 0.1)
        wiz.collect(None)
        st = wiz.state()
        assert st.can_accept, st.message
        assert st.result["pivot"]["rms_mm"] < 0.5 and st.result["check"]["error_mm"] < 0.5
        assert abs(np.linalg.norm(st.result["spin"]["n_tool"]) - 1) < 1e-6
        tip_before = stack.cfg.tool.tip_mm
        wiz.accept()
    finally:
        wiz.close()
    assert stack.cfg.tool.tip_mm != tip_before and Path(wiz.state().accepted).name == "TOOL.yaml"


def test_registration_wizard_finds_the_frame_and_accepting_sets_it(stack):
    wiz = RegistrationWizard(stack)
    wiz.find()
    for _ in range(600):
        if wiz.state().phase != "finding":
            break
        time.sleep(0.05)
    st = wiz.state()
    assert st.phase == "found" and st.can_accept and st.result["fre_mm"] < 0.3 and len(st.rows) == 4
    v0 = stack.registration.get().version
    wiz.accept()
    wiz.close()
    info = stack.registration.get()
    assert info.version == v0 + 1 and info.method == "markers" and Path(info.details["file"]).is_file()


def test_old_or_foreign_calibrations_warn():
    from datetime import datetime, timezone

    from engine.calibration.files import CalibrationRef

    cfg = load_config(ROOT / "config" / "default.yaml")
    refs = (CalibrationRef("carm", "/x/SOURCE.yaml", "0" * 64, {"date_utc": "2026-01-02T00:00:00Z",
                                                                   "c_arm_model": "Ziehm Vision RFD"}),)
    w = setup_warnings(dataclasses.replace(cfg, calibrations=refs), 30.0, datetime(2026, 12, 15, tzinfo=timezone.utc))
    assert len(w) == 2 and "347 days old" in w[0] and "Ziehm" in w[1]
    assert setup_warnings(cfg) == []
