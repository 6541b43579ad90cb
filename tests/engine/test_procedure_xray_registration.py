"""Register from X-rays in the running procedure (4 mm phantom, 128-pixel shots, a light
search): allowed once AP and inlet are accepted; runs on its own thread with progress; a
cancelled, a rejected and an accepted run, each journaled with its inputs; the accepted
one is set (near the simulated truth), the preview and guidance follow, the shots are
re-anchored; a refused result cannot be accepted; not while drilling."""

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from engine.autopilot.headless import HeadlessOperator, ManualClock
from engine.autopilot.operator import AutopilotError
from engine.ct.phantom import view_direction, view_target
from engine.events import PreviewFrameEvent
from engine.geometry import RigidTransform, pose_distance
from engine.procedure_events import GuidanceEvent, MessageEvent, ShotEvent
from engine.procedure_xray_registration import XrayRegistrationLive
from engine.registration_xray.pose import target_error_mm, target_points
from engine.session import Session
from engine.stack import build_stack
from engine.xray_registration_events import XrayRegistrationEvent, XrayRegistrationProgress
from xreg_scenes import LIGHT, TINY, phantom4_ct, unregistered


@pytest.fixture(scope="module")
def phantom4():
    return phantom4_ct()


def unregistered_cfg(cfg, tmp_path, xreg):
    return unregistered(cfg, tmp_path, xreg, numba_threads=1)


class Running:
    """A started stack on a manual clock, its procedure events collected (with the real time
    each arrived); stopped on exit."""

    def __init__(self, cfg, ct, folder):
        self.clock = ManualClock()
        self.stack = build_stack(cfg, folder, clock=self.clock, ct=ct)
        self.events = []
        self.stack.procedure.subscribe(lambda e: self.events.append((time.monotonic(), e)))
        self.stack.engine.subscribe(lambda e: self.events.append((time.monotonic(), e))
                                    if isinstance(e, PreviewFrameEvent) else None)
        self.stack.start()
        self.op = HeadlessOperator(self.stack, self.clock)
        self.op.elapse(0.5)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.op.close()
        self.stack.stop()

    def of(self, cls):
        return [e for _, e in list(self.events) if isinstance(e, cls)]

    def allowed(self, action):
        return self.op.state().allowed[action]

    def take_ap_and_inlet(self):
        if self.op.state().side != "left":
            self.op.act("select_side", "left")
        for v in ("ap", "inlet"):
            self.stack.sim_or.aim_carm(view_direction(v), view_target(v))
            self.op.elapse(1.0)
            self.op.act("capture")
            self.op.act("accept")

    def register(self):
        self.op.act("register_xray")
        return self.op.wait_xray_registration(120.0)


def test_cancel_reject_accept_each_journaled_the_accepted_one_in_use(cfg, tmp_path, phantom4):
    c = unregistered_cfg(cfg, tmp_path, LIGHT)
    with Running(c, phantom4, tmp_path / "s") as r:
        ok, why = r.allowed("register_xray")
        assert not ok and "accept an AP and an inlet" in why
        assert not r.allowed("accept_xray_registration")[0]
        r.op.act("select_side", "left")
        assert r.op.state().prompt.startswith("Not registered (no DRR): find the AP view with X-rays")
        r.take_ap_and_inlet()
        assert r.allowed("register_xray") == (True, "")
        assert "press Register from X-rays" in r.op.state().prompt
        ap, inlet = (r.op.state().accepted["left"][v] for v in ("ap", "inlet"))

        # cancelled: within one evaluation, nothing set, journaled
        r.op.act("register_xray")
        assert r.op.xray_registration().status == "running"
        assert r.op.state().prompt.startswith("Registering from X-rays")
        assert any(t.name == "xray-registration" for t in threading.enumerate())   # its own thread
        r.op.act("cancel_xray_registration")
        ev = r.op.wait_xray_registration(30.0)
        assert ev.status == "cancelled" and ev.T_P_Pre is None
        assert r.stack.session.xray_registrations[-1]["outcome"] == "cancelled"

        # rejected: the result is shown, then dropped; the registration stays unknown
        ev = r.register()
        assert ev.status == "done" and ev.trusted, ev.reasons
        assert ev.shot_ids == (ap, inlet) and ev.start == "standard views"
        assert r.allowed("register_xray") == (False, "accept or reject the last result first")
        assert r.allowed("accept_xray_registration") == (True, "")
        r.op.act("reject_xray_registration")
        assert r.op.xray_registration().status == "rejected" and not r.stack.registration.get().known
        rejected = r.stack.session.xray_registrations[-1]
        assert rejected["outcome"] == "rejected" and np.allclose(rejected["details"]["T_P_Pre"], ev.T_P_Pre)
        assert rejected["details"]["shot_ids"] == [ap, inlet]

        # accepted: set, journaled with its inputs, near the truth; preview, guidance, shots follow
        n_events = len(r.events)
        t0 = time.monotonic()
        ev = r.register()
        wall = time.monotonic() - t0
        progress = [(t, e) for t, e in r.events[n_events:] if isinstance(e, XrayRegistrationProgress)]
        assert progress and all(e.run == ev.run for _, e in progress)
        assert [e.fraction for _, e in progress] == sorted(e.fraction for _, e in progress)
        assert len(progress) <= 10 * wall + 12           # ≤ 10 Hz, plus one per stage and shot check
        assert ev.status == "done" and ev.trusted and ev.seconds > 0
        said = [m.text for m in r.of(MessageEvent)]
        assert said[-1].startswith("registration from X-rays done") and "accept or reject" in said[-1], said
        assert [(rv.shot_id, rv.view) for rv in ev.reviews] == [(ap, "ap"), (inlet, "inlet")]
        for rv in ev.reviews:
            assert rv.shot.dtype == np.uint8 and rv.edges.shape == rv.shot.shape + (3,)
            assert rv.checkerboard.shape == rv.shot.shape and "S" in rv.labels["top"]
            assert (rv.edges != rv.shot[..., None]).any(axis=2).sum() > 50    # edges drawn in colour
        r.op.act("accept_xray_registration")
        info = r.stack.registration.get()
        assert info.method == "xray" and np.allclose(info.T_P_Pre.matrix, ev.T_P_Pre)
        truth = r.stack.sim_or.T_P_Pre_true
        centre = np.asarray(ev.details["centre_pre_mm"])
        assert target_error_mm(info.T_P_Pre, truth, target_points(centre)) < 1.0
        assert pose_distance(info.T_P_Pre, truth)[1] < 0.5
        rec = r.stack.session.registrations[-1]
        d = rec["details"]
        assert rec["method"] == "xray" and np.allclose(rec["T_P_Pre"], ev.T_P_Pre)
        assert d["shot_ids"] == [ap, inlet] and d["views"] == {ap: "ap", inlet: "inlet"} and d["trusted"]
        assert d["start"]["method"] == "standard views" and np.asarray(d["start"]["T_P_Pre"]).shape == (4, 4)
        assert d["similarity"] == round(ev.similarity, 6) and [s["name"] for s in d["shots"]] == [ap, inlet]
        assert d["config"]["min_similarity"] == 0.7 and d["seconds"] > 0
        refreshed = [e for e in r.of(ShotEvent) if e.refreshed]
        assert {e.shot_id for e in refreshed} >= {ap, inlet}
        assert all(e.T_pre_source is not None and e.frustum is not None for e in refreshed)
        assert r.stack.procedure.shots[ap].T_pre_source is not None
        r.op.elapse(1.0)
        assert r.op.preview() is not None                                   # the DRR preview started
        g = r.of(GuidanceEvent)[-1]
        assert g.status != "no_registration", g.reason
        r.op.act("register_xray")                                           # again: from the one in use
        assert r.op.xray_registration().start == "current"
        r.op.act("cancel_xray_registration")
        assert r.op.wait_xray_registration(30.0).status == "cancelled"
        assert r.stack.registration.get().method == "xray"
        folder = r.stack.session.folder
    back = Session.open(folder, readonly=True)                              # the journal reads back
    assert [x["outcome"] for x in back.xray_registrations] == ["cancelled", "rejected", "cancelled"]
    assert back.registrations[-1]["method"] == "xray" and back.registrations[-1]["details"]["shot_ids"] == [ap, inlet]


def test_a_refused_result_is_shown_but_cannot_be_accepted(cfg, tmp_path, phantom4):
    c = unregistered_cfg(cfg, tmp_path, TINY)
    with Running(c, phantom4, tmp_path / "s") as r:
        r.take_ap_and_inlet()
        ev = r.register()
        assert ev.status == "done" and not ev.trusted and "below 0.999" in ev.reasons[0]
        assert len(ev.reviews) == 2                                         # shown all the same
        ok, why = r.allowed("accept_xray_registration")
        assert not ok and "the trust checks refused it" in why
        with pytest.raises(AutopilotError, match="refused"):
            r.op.act("accept_xray_registration")
        assert not r.stack.registration.get().known
        r.op.act("reject_xray_registration")
        assert r.stack.session.xray_registrations[-1]["outcome"] == "refused"
        assert r.of(XrayRegistrationEvent)[-1].status == "rejected"


def test_not_while_drilling_nor_without_a_pair(cfg):
    ct = SimpleNamespace(plans={}, volume=SimpleNamespace(center_lps=lambda: np.zeros(3)))
    live = XrayRegistrationLive(cfg, ct, None, None, lambda ev: None, lambda n: None)
    T = RigidTransform.identity().matrix
    shots = {"1": SimpleNamespace(shot_id="1", view="ap", purpose="hunting", overlay_ok=True, T_P_source=T),
             "2": SimpleNamespace(shot_id="2", view="inlet", purpose="hunting", overlay_ok=True, T_P_source=T)}
    accepted = {"left": {"ap": "1", "inlet": "2"}}
    assert live.allowed("left", accepted, shots, drilling=False)["register_xray"] == (True, "")
    ok, why = live.allowed("left", accepted, shots, drilling=True)["register_xray"]
    assert not ok and "not while drilling" in why
    assert not live.allowed("left", accepted, shots, False)["cancel_xray_registration"][0]
