"""Guidance and the live assessment in the running engine and procedure (no Qt): the
GuidanceEvent while hunting (zero at the target pose, the target view's DRR), "Return to"
a stored view (the stored X-ray handed over, the same deltas, no exposure), refusals, the
live AssessmentEvent in the drill step against the assessor on the true cannula pose, and
the predicted / achieved diameters journaled into the session and its report.
(2 mm phantom, noise-free tracker and calibration so the expected values are exact.)"""

import dataclasses
import threading
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from engine.autopilot.headless import HeadlessOperator, ManualClock
from engine.config import load_config
from engine.ct.source import load_configured_ct
from engine.procedure_events import (AssessmentEvent, GuidanceEvent, MessageEvent, OverlayEvent,
                                     StoredViewEvent, TargetViewEvent)
from engine.stack import build_stack
from engine.tracking.carm_kinematics import JOINTS

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def quiet_stack(tmp_path):
    cfg = load_config(ROOT / "config" / "default.yaml")
    cfg = dataclasses.replace(
        cfg, ct=dataclasses.replace(cfg.ct, phantom_voxel_mm=2.0),
        session=dataclasses.replace(cfg.session, folder=str(tmp_path / "sessions"), min_free_gb=0.0),
        xray=dataclasses.replace(cfg.xray, image_px=384, calibration_error_mm=0.0),
        tracking=dataclasses.replace(cfg.tracking, sim=dataclasses.replace(cfg.tracking.sim, noise_mm=0.0,
                                                                             noise_deg=0.0)),
        drr=dataclasses.replace(cfg.drr, preview_px=128),
        # the exact registration: a 1e-3 mm comparison below (the demo's marker registration is 0.03 mm off)
        registration=dataclasses.replace(cfg.registration, state="known"))
    ct = load_configured_ct(cfg)
    clock = ManualClock()
    stack = build_stack(cfg, tmp_path / "session", clock=clock, ct=ct)
    events, cv = [], threading.Condition()

    def keep(ev):
        with cv:
            events.append(ev)
            cv.notify_all()
    stack.procedure.subscribe(keep)
    stack.start()
    op = HeadlessOperator(stack, clock)
    op.sim_or.set_carm(orbital=10.0, angular=-8.0, lift=120.0, inout=20.0)    # off every view
    op.elapse(0.5)

    def wait_for(pred, timeout=10.0):
        """The events so far that match, once one does (real seconds: the workers' own time)."""
        deadline = time.monotonic() + timeout
        with cv:
            while not any(pred(e) for e in events):
                left = deadline - time.monotonic()
                assert left > 0, "no such event"
                cv.wait(left)
            return [e for e in events if pred(e)]
    try:
        yield stack, op, wait_for, ct
    finally:
        op.close()
        stack.stop()


def go_to(op, g):
    """Put the simulated C-arm on a guidance reading's target joints; let the tracker see it."""
    op.sim_or.set_carm(**asdict(g.joints_target))
    op.elapse(0.3)
    return op.guidance()


def shoot_and_accept(op):
    st = op.act("capture")
    assert st.pending
    return op.act("accept")


def test_guidance_while_hunting_and_return_to_a_stored_view(quiet_stack):
    stack, op, wait_for, _ = quiet_stack
    op.act("select_side", "left")
    g = op.guidance()
    assert (g.view, g.mode, g.status, g.reached) == ("ap", "standard", "ok", False)
    assert {d.joint: d.unit for d in g.deltas} == {"orbital": "deg", "angular": "deg", "lift": "mm",
                                                   "wigwag": "mm", "inout": "mm"}
    at = go_to(op, g)
    assert at.reached and max(abs(d.delta) for d in at.deltas) < 1e-6, [d.delta for d in at.deltas]
    drr = wait_for(lambda e: isinstance(e, TargetViewEvent) and e.view == "ap")[-1]
    assert drr.image is not None and drr.image.shape == (128, 128) and drr.labels is not None
    assert np.allclose(drr.T_pre_source, at.T_pre_source_target)
    ap_joints = asdict(op.sim_or.carm_joints())
    shoot_and_accept(op)
    g = op.guidance()
    assert g.view == "inlet" and g.mode == "standard" and not g.reached
    inlet = go_to(op, g)
    assert inlet.reached
    n_shots = len(stack.session.workflow.shots)

    st = op.act("return_to", "ap")                       # review the AP: back to its stored pose
    assert st.returning_to == "ap" and st.allowed["return_to"] == (True, "")
    stored = wait_for(lambda e: isinstance(e, StoredViewEvent) and e.view == "ap")[-1]
    assert stored.shot is not None and stored.shot_id == st.accepted["left"]["ap"]
    r = op.guidance()
    assert (r.view, r.mode, r.shot_id, r.reached) == ("ap", "return", stored.shot_id, False)
    for k in JOINTS:                                     # the way back: AP's joints minus the inlet's
        want = ap_joints[k] - getattr(inlet.joints_now, k)
        assert abs(getattr(r.joints_delta, k) - want) < 1e-6, k
    back = go_to(op, r)
    assert back.reached and back.mode == "return"
    assert len(stack.session.workflow.shots) == n_shots   # reaching a view again took no exposure

    st = op.act("return_to", None)                       # the return ends: the step's own view again
    assert st.returning_to is None and op.guidance().view == "inlet" and op.guidance().mode == "standard"
    assert wait_for(lambda e: isinstance(e, StoredViewEvent) and e.shot is None)
    assert st.allowed["return_to:teardrop"][0] is False and "no accepted Teardrop" in st.allowed["return_to:teardrop"][1]
    stack.procedure.do("return_to", "teardrop")
    assert stack.procedure.wait_until_idle(10)
    assert wait_for(lambda e: isinstance(e, MessageEvent) and "no accepted Teardrop" in e.text)
    # a reference pose: the simulated C-arm's own joints give back the base it has (the room)
    stack.procedure.do("carm_reference", {"tilt": 3.0})
    assert stack.procedure.wait_until_idle(10)
    assert wait_for(lambda e: isinstance(e, MessageEvent) and "reference not taken" in e.text)
    stack.procedure.do("carm_reference", asdict(op.sim_or.carm_joints()))
    assert stack.procedure.wait_until_idle(10)
    assert wait_for(lambda e: isinstance(e, MessageEvent) and "base frame set" in e.text)
    assert np.allclose(stack.procedure.guidance.guide.T_S_Base.matrix, np.eye(4), atol=1e-6)


def test_live_assessment_in_the_drill_step_and_the_achieved_diameter_in_the_report(quiet_stack):
    from engine.assessment import Assessor
    from engine.report import build_report

    stack, op, wait_for, ct = quiet_stack
    plan = ct.plans["left"]
    op.act("select_side", "left")
    for view in ("ap", "inlet", "teardrop"):
        assert op.guidance().view == view
        go_to(op, op.guidance())
        shoot_and_accept(op)
    assert op.state().step == "drill" and op.guidance().mode == "off"
    entry, target = np.asarray(plan["entry"], float), np.asarray(plan["target"], float)
    n = (target - entry) / np.linalg.norm(target - entry)
    op.sim_or.set_tool_pose(entry - 10.0 * n, n)          # 10 mm above the entry, along the plan
    op.elapse(0.3)
    t_placed = op.now()
    live = wait_for(lambda e: isinstance(e, AssessmentEvent) and e.kind == "live" and e.status == "ok"
                    and e.t_pose >= t_placed)[-1]
    a = Assessor.for_volume(ct.volume, stack.cfg.assessment, stack.cfg.resolve(stack.cfg.assessment.cache_folder))
    tip, axis = op.sim_or.true_tool_in_ct()
    truth = a.assess_from_tip(tip, axis)                  # the same map on the true cannula pose
    assert np.linalg.norm(live.entry_pre - np.asarray(truth.entry)) < 1e-3
    for k, d in truth.by_length().items():
        assert abs(live.diameters_mm[k] - d) < 0.02, (k, live.diameters_mm, truth.by_length())
    assert live.verdict in ("ok", "tight") and live.colour in ("green", "amber")
    assert np.linalg.norm(live.entry_pre - entry) < 3.0   # the plan's entry is on the dorsal surface
    op.elapse(0.2)
    ov = wait_for(lambda e: isinstance(e, OverlayEvent) and e.verdict is not None)[-1]
    assert ov.colour in ("green", "amber")

    op.act("start_drilling")
    for depth in np.linspace(0.0, 70.0, 8):               # the drill advances along its axis
        op.sim_or.set_tool_pose(entry + depth * n, n)
        op.elapse(0.5)
    st = op.act("drilling_done")
    sd = st.safe_diameters["left"]
    assert sd["predicted"] == {k: pytest.approx(v, abs=0.02) for k, v in truth.by_length().items()}
    tip, axis = op.sim_or.true_tool_in_ct()
    achieved = a.assess_from_tip(tip, axis).by_length()   # the drilled channel's own entry, behind the tip
    assert sd["achieved"] == {k: pytest.approx(v, abs=0.02) for k, v in achieved.items()}
    assert op.state().step == "verify"
    wait_for(lambda e: isinstance(e, AssessmentEvent) and e.status == "off")   # no live numbers after drilling
    report = build_report(stack.session)
    assert report["sides"]["left"]["max_safe_diameter_mm"] == sd["achieved"]
    assert report["sides"]["left"]["predicted_safe_diameter_mm"] == sd["predicted"]
    assert all(v > 0 for v in sd["achieved"].values())


def test_a_real_carm_has_no_guidance_until_its_base_is_known_then_a_reference_pose_gives_it():
    """Not the simulated OR and no ``guidance.T_S_Base``: "no_base"; a reference pose at
    known joints (as its display reads them) sets the base, and the deltas follow."""
    from engine.events import MarkerView, TrackingEvent
    from engine.geometry import RigidTransform, rotation_about
    from engine.procedure_guidance import GuidanceLive
    from engine.registration_state import CurrentRegistration
    from engine.tracking.carm_kinematics import CArmJoints, CArmKinematics

    cfg = load_config(ROOT / "config" / "default.yaml")
    cfg = dataclasses.replace(cfg, tracking=dataclasses.replace(cfg.tracking, source="igtl://127.0.0.1:18944"))
    T_S_Base = RigidTransform.from_rt(rotation_about([0, 0, 1], 30.0), [500.0, -2000.0, 0.0])   # where it stands
    T_S_Pre = T_S_Base @ RigidTransform.from_rt(np.column_stack([[0, 1, 0], [0, 0, 1], [1, 0, 0]]), [0, 0, 1000])
    reg = CurrentRegistration(cfg.registration.T_P_Pre, "config")
    T_S_P = T_S_Pre @ reg.T_P_Pre.inverse()
    kin = CArmKinematics(source_to_isocenter_mm=cfg.carm.source_to_isocenter_mm)

    def marker_at(j):
        return (T_S_Base @ kin.source_pose(j) @ cfg.carm.T_C_Source.inverse()).matrix

    out = []
    g = GuidanceLive(cfg, out.append, reg, None, {"ap": np.zeros(3), "inlet": np.zeros(3)}, clock=lambda: 1.0)
    g.update("left", "ap", {}, {})
    assert out[-1].status == "no_base" and "T_S_Base" in out[-1].reason
    here = CArmJoints(orbital=5.0, angular=-3.0, lift=180.0, wigwag=1.0, inout=80.0)

    def track(j):
        g.on_event(TrackingEvent(1.0, {"carm": MarkerView("carm", "C", "ok", marker_at(j), 0.0, ""),
                                       "patient": MarkerView("patient", "P", "ok", T_S_P.matrix, 0.0, "")}, 2))
    track(here)
    assert out[-1].status == "no_base"
    g.set_reference(here, RigidTransform(marker_at(here)))
    assert np.allclose(g.guide.T_S_Base.matrix, T_S_Base.matrix, atol=1e-9)
    track(here)
    r = out[-1]
    assert r.status == "ok" and abs(r.joints_now.orbital - 5.0) < 1e-9
    assert abs(r.joints_target.orbital) < 1e-9 and abs(r.joints_target.angular) < 1e-9   # AP: the beam up
    track(r.joints_target)
    assert out[-1].reached and max(abs(d.delta) for d in out[-1].deltas) < 1e-6


def test_after_both_sides_the_prompt_says_both_are_done(quiet_stack):
    """One side done: "select the other side"; both done: the report, not another side."""
    stack, op, wait_for, ct = quiet_stack
    for side in ("left", "right"):
        op.act("select_side", side)
        while op.state().step in ("ap", "inlet", "teardrop"):
            go_to(op, op.guidance())
            shoot_and_accept(op)
        assert op.state().step == "drill", op.state().step
        op.act("start_drilling")
        op.act("drilling_done")
        assert op.state().step == "verify"
        op.act("select_view", "teardrop")
        op.act("return_to", "teardrop")              # the guidance back to the accepted pose
        go_to(op, op.guidance())
        shoot_and_accept(op)
        op.act("next")
        st = op.state()
        assert st.step == "done", st.step
        if side == "left":
            assert st.prompt.startswith("LEFT side complete — select the other side"), st.prompt
        else:
            assert st.prompt.startswith("Both sides complete"), st.prompt
            assert {"left", "right"} <= set(st.summaries)
