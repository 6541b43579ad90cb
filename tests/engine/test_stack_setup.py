"""The running stack and the set-up: the marker registration set and journaled when the CT
loads (or refused, unknown, with a message), calibration shots (side-less, counted in no
side's views, with the phantom's pose), and a calibration put in use while running."""

import dataclasses

import numpy as np
import pytest

from engine.autopilot.headless import HeadlessOperator, ManualClock
from engine.ct.phantom import REFERENCE_FRAME_POSE, build_phantom
from engine.ct.phantom_build import assemble
from engine.ct.source import LoadedCT
from engine.ct.volume import Volume
from engine.geometry import RigidTransform, pose_distance
from engine.procedure_events import MessageEvent, RegistrationEvent
from engine.stack import build_stack


@pytest.fixture(scope="module")
def phantom4():
    return build_phantom(4.0)


@pytest.fixture
def small_cfg(cfg, tmp_path):
    return dataclasses.replace(cfg, xray=dataclasses.replace(cfg.xray, image_px=128),
                               drr=dataclasses.replace(cfg.drr, preview_px=64, backend="cpu"),
                               session=dataclasses.replace(cfg.session, folder=str(tmp_path), min_free_gb=0.0))


class Running:
    """A started stack on a manual clock with its procedure events collected; stopped on exit."""

    def __init__(self, cfg, ct, folder):
        self.clock = ManualClock()
        self.stack = build_stack(cfg, folder, clock=self.clock, ct=ct)
        self.events = []
        self.stack.procedure.subscribe(self.events.append)
        self.stack.start()
        self.op = HeadlessOperator(self.stack, self.clock)

    def __enter__(self):
        self.op.elapse(0.5)
        return self

    def __exit__(self, *exc):
        self.op.close()
        self.stack.stop()

    def of(self, cls):
        return [e for e in list(self.events) if isinstance(e, cls)]


def test_the_marker_registration_is_set_journaled_and_the_truth_of_the_simulated_or(small_cfg, phantom4, tmp_path):
    vol, plans = phantom4
    with Running(small_cfg, LoadedCT(vol, plans, "phantom 4 mm"), tmp_path / "s") as r:
        info = r.stack.registration.get()
        assert info.method == "markers" and info.version == 1 and info.details["fre_mm"] < 0.3
        assert r.stack.sim_or.T_P_Pre_true.matrix.tolist() == REFERENCE_FRAME_POSE.inverse().matrix.tolist()
        assert pose_distance(info.T_P_Pre, r.stack.sim_or.T_P_Pre_true)[0] < 0.3
        ev = r.of(RegistrationEvent)[-1]
        assert ev.known and ev.method == "markers" and ev.details["marker_sha256"]
        assert r.stack.session.registrations[-1]["method"] == "markers"
        assert r.stack.session.registrations[-1]["details"]["fre_mm"] == info.details["fre_mm"]


def test_a_ct_without_the_frame_is_unknown_with_a_message_never_a_wrong_registration(small_cfg, phantom4, tmp_path):
    hu, aff = assemble(4.0)
    ct = LoadedCT(Volume(hu, aff), phantom4[1], "no frame")
    with Running(small_cfg, ct, tmp_path / "s") as r:
        info = r.stack.registration.get()
        assert info.T_P_Pre is None and info.method == "markers" and "sphere(s)" in info.details["error"]
        msgs = [m.text for m in r.of(MessageEvent) if m.level == "error"]
        assert any(t.startswith("not registered: register-markers:") for t in msgs), msgs
        assert r.stack.session.registrations[-1]["T_P_Pre"] is None


def test_calibration_shots_are_side_less_and_carry_the_phantom_pose(small_cfg, phantom4, tmp_path):
    from engine.report import build_report
    from engine.session import Session
    from engine.session_store import read_meta

    vol, plans = phantom4
    with Running(small_cfg, LoadedCT(vol, plans, "phantom 4 mm"), tmp_path / "s") as r:
        sim, proc = r.stack.sim_or, r.stack.procedure
        sim.set_patient_in_beam(False)
        sim.place_calibration_phantom()
        r.op.elapse(1.0)
        proc.do("capture", {"purpose": "calibration"})
        assert proc.wait_until_idle(30)
        r.op.elapse(0.5)
        (ev,) = proc.shots.values()
        assert ev.purpose == "calibration" and ev.side is None and ev.view is None
        assert proc.state().confirm is None                     # no side was asked for
        assert not any("flagged" in m.text for m in r.of(MessageEvent))
        meta = read_meta(r.stack.session.shots_dir, ev.shot_id)
        T = np.asarray(meta["tracker_poses"][small_cfg.markers.calibration])
        assert np.linalg.norm(T[:3, 3] - sim.true_T_S_Cali().t) < 0.3       # the median of the 200 ms
        assert ev.image.max() > 0.5 and np.percentile(ev.image, 50) == pytest.approx(0.0, abs=0.05)
    report = build_report(Session.open(tmp_path / "s", readonly=True))
    assert report["totals"]["calibration_xrays"] == 1 and report["totals"]["unassigned_xrays"] == 0
    assert report["sides"] == {}


def test_a_calibration_put_in_use_moves_every_later_shot_and_is_journaled(small_cfg, phantom4, tmp_path):
    from engine.calibration.files import read_calibration_file
    from engine.kinematics import anchor_shot
    from engine.report import build_report
    from engine.session import Session

    vol, plans = phantom4
    with Running(small_cfg, LoadedCT(vol, plans, "phantom 4 mm"), tmp_path / "s") as r:
        sim, stack = r.stack.sim_or, r.stack
        true = sim.true_T_C_Source()
        with pytest.raises(ValueError, match="not a carm"):
            stack.apply_calibration("carm", {"K": np.eye(3)}, {"method": "x"})
        new = stack.apply_calibration("carm", {"T_C_Source": true}, {"method": "test", "rms_px": 0.1},
                                      tmp_path / "SOURCE.yaml")
        stack.apply_calibration("tool", {"tip_mm": (0.0, 0.0, 251.0)}, {"method": "test", "pivot_rms_mm": 0.2})
        assert stack.procedure.wait_until_idle(10)
        assert new.carm.T_C_Source is true and stack.engine.T_C_Source is true
        assert stack.procedure.cfg.tool.tip_mm == (0.0, 0.0, 251.0) and stack.cfg.carm.T_C_Source is true
        assert np.allclose(stack.procedure.live.tool.tip_mm, [0, 0, 251.0])
        stack.session.do("select_side", "left")
        stack.procedure.do("capture")
        assert stack.procedure.wait_until_idle(30)
        r.op.elapse(0.5)
        (ev,) = stack.procedure.shots.values()
        # the true gantry and patient poses with the true T_C_Source: the true source; the
        # shot's anchored pose must be that, within tracker noise (the nominal is 1.3 mm off)
        T_S_C = sim.true_T_S_Source() @ true.inverse()
        want = anchor_shot(sim.T_S_P(), T_S_C, true)
        assert pose_distance(RigidTransform(ev.T_P_source), want)[0] < 0.4
        assert pose_distance(anchor_shot(sim.T_S_P(), T_S_C, sim.T_C_Source), want)[0] > 1.0
    s = Session.open(tmp_path / "s", readonly=True)
    assert [c["kind"] for c in s.calibrations] == ["carm", "tool"]
    # saved, it is a SOURCE.yaml a config loads, and the journal holds that file's hash
    values, record, sha = read_calibration_file(tmp_path / "SOURCE.yaml", "carm")
    assert np.allclose(values.T_C_Source.matrix, true.matrix) and record["rms_px"] == 0.1
    assert s.calibrations[0]["file"] == str(tmp_path / "SOURCE.yaml") and s.calibrations[0]["sha256"] == sha
    assert s.calibrations[1]["file"] == "" and len(s.calibrations[1]["sha256"]) == 64
    setup = build_report(s)["setup"]
    assert setup["registration"]["method"] == "markers"
    assert setup["calibrations"][0]["rms_px"] == 0.1 and setup["calibrations"][1]["pivot_rms_mm"] == 0.2
