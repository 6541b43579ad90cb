"""The S2AI workflow state machine: every transition and guard, counts, shared views, timers.

Timers run on a fake clock (no sleeps). Counts after scripted sequences are checked against
hand counts written beside them.
"""

import pytest

from engine.config import Config, SessionConfig, XRay
from engine.workflow import ACTIONS, Workflow
from engine.workflow_model import PHASES, ShotTag, WorkflowError


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t

    def tick(self, dt):
        self.t += dt


@pytest.fixture
def clock():
    return Clock()


@pytest.fixture
def wf(clock):
    w = Workflow(exposure_s=0.1, clock=clock)
    w.events = []
    w.subscribe(w.events.append)
    return w


class Ids:
    n = 0

    def __call__(self):
        Ids.n += 1
        return f"s{Ids.n:03d}"


new_id = Ids()


def shoot(wf, decision=None, **tag):
    """Capture (optionally with an explicit tag) then accept/reject; returns the shot id."""
    sid = new_id()
    wf.capture(sid, ShotTag(**tag) if tag else None)
    if decision:
        getattr(wf, decision)()
    return sid


def kinds(wf):
    out = [e.kind for e in wf.events]
    wf.events.clear()
    return out


def refused(wf, action, arg=None, words=""):
    ok, reason = wf.can(action, arg)
    assert not ok and words in reason, (action, reason)
    with pytest.raises(WorkflowError) as e:
        wf.do(action, arg)
    assert e.value.reason == reason and e.value.action == action


def to_drill(wf, side="left"):
    wf.select_side(side)
    for _ in range(3):
        if wf.side().step != "drill":
            shoot(wf, "accept")
    assert wf.side().step == "drill"


# -- the start -------------------------------------------------------------------------
def test_initial_state_only_capture_and_side_selection_allowed(wf):
    allowed = wf.allowed_actions()
    assert set(ACTIONS) <= set(allowed)
    assert {"select_side:left", "select_side:right", "retake:ap", "select_view:teardrop"} <= set(allowed)
    assert {k for k, (ok, _) in allowed.items() if ok} == {"capture", "select_side", "select_side:left",
                                                           "select_side:right"}
    for action in ("accept", "reject", "retake", "back", "next", "start_drilling", "drilling_done",
                   "abandon_side"):
        refused(wf, action, words="select a side first")
    refused(wf, "select_view", "ap", words="select a side first")
    refused(wf, "select_side", "middle", words="side must be one of")
    with pytest.raises(ValueError):
        wf.can("fly")
    with pytest.raises(ValueError):
        wf.do("capture")


def test_capture_without_a_side_or_for_calibration_is_recorded_without_a_decision(wf):
    a = wf.capture("a")
    b = wf.capture("b", wf.tag_for_capture("calibration"))
    assert a.tag == ShotTag(None, None, "hunting") and a.status == {None: "recorded"}
    assert b.tag == ShotTag(None, None, "calibration")
    wf.select_side("left")
    c = wf.capture("c", ShotTag(None, None, "calibration"))
    assert c.status == {None: "recorded"} and wf.side().pending is None
    d = wf.capture("d", ShotTag("left", "teardrop", "hunting"))    # not the step's view
    assert d.status == {"left": "recorded"} and wf.side().pending is None
    assert wf.counts("left")["teardrop"]["xrays"] == 1 and wf.counts("left")["teardrop"]["pending"] == 1
    from engine.workflow_counts import totals
    assert totals(wf.shots.values()) == {"xrays": 4, "calibration_xrays": 2, "unassigned_xrays": 1,
                                         "fluoro_time_s_estimated": 0.4}
    with pytest.raises(ValueError):
        wf.capture("a")


def test_shot_tags_invalid_values_are_refused():
    with pytest.raises(ValueError):
        ShotTag("middle", "ap", "hunting")
    with pytest.raises(ValueError):
        ShotTag("left", "lateral", "hunting")
    with pytest.raises(ValueError):
        ShotTag("left", "ap", "fun")


# -- within a view ---------------------------------------------------------------------
def test_hunting_pending_reject_accept_and_their_events(wf):
    wf.select_side("left")
    assert kinds(wf) == ["side_selected"]
    assert wf.view_state() == "hunting" and wf.side().step == "ap"
    refused(wf, "accept", words="no shot pending")
    refused(wf, "reject", words="no shot pending")
    refused(wf, "next", words="accept a AP shot first")
    refused(wf, "back", words="AP is the first view")
    refused(wf, "retake", words="AP has no accepted shot")
    refused(wf, "select_view", "ap", words="until drilling")
    s1 = wf.capture("p1")
    assert s1.tag == ShotTag("left", "ap", "hunting") and wf.view_state() == "pending"
    assert kinds(wf) == ["shot_captured"]
    for action in ("next", "back"):
        refused(wf, action, words="decide on the pending shot first")
    refused(wf, "select_side", "right", words="decide on the pending shot first")
    wf.reject()
    assert wf.view_state() == "hunting" and s1.status == {"left": "rejected"}
    assert kinds(wf) == ["shot_rejected"]
    wf.capture("p2")
    wf.accept()
    assert kinds(wf) == ["shot_captured", "shot_accepted", "shot_shared", "step_changed"]
    assert wf.side().step == "inlet" and wf.side().accepted == {"ap": "p2"}


def test_a_new_exposure_while_one_is_pending_rejects_it_and_becomes_pending(wf):
    wf.select_side("right")
    wf.capture("x1")
    wf.capture("x2")
    assert wf.shots["x1"].status == {"right": "rejected"} and wf.shots["x1"].superseded
    assert wf.side().pending == "x2"
    assert "shot_superseded" in kinds(wf)
    c = wf.counts("right")["ap"]
    # hand count: 2 exposures, x1 superseded (rejected), x2 pending
    assert (c["xrays"], c["rejected"], c["superseded"], c["pending"], c["accepted"]) == (2, 1, 1, 1, 0)


def test_retake_back_next_and_capture_on_an_accepted_view(wf):
    wf.select_side("left")
    ap = shoot(wf, "accept")
    inlet = shoot(wf, "accept")
    assert wf.side().step == "teardrop"
    wf.back()
    assert wf.side().step == "inlet" and wf.view_state() == "accepted"
    wf.back()
    assert wf.side().step == "ap"
    wf.next()
    wf.next()
    assert wf.side().step == "teardrop"
    refused(wf, "retake", "lateral", words="view must be one of")
    wf.events.clear()
    wf.retake("ap")
    assert kinds(wf) == ["view_retaken", "step_changed"]
    assert wf.side().step == "ap" and "ap" not in wf.side().accepted
    assert wf.shots[ap].status["left"] == "retaken"
    ap2 = shoot(wf, "accept")      # AP again: on to the first view not accepted (teardrop)
    assert wf.side().step == "teardrop" and wf.side().accepted["ap"] == ap2
    wf.back()                       # review the accepted inlet, then expose it again
    wf.capture("inlet-again")
    assert wf.shots[inlet].status["left"] == "retaken" and wf.view_state() == "pending"
    wf.reject()
    assert wf.view_state() == "hunting" and "inlet" not in wf.side().accepted
    c = wf.counts("left")
    # hand count: AP 2 exposures (ap retaken, ap2 accepted) -> accepted 2, retaken 1;
    # inlet 2 (inlet retaken by the new exposure, inlet-again rejected)
    assert (c["ap"]["xrays"], c["ap"]["accepted"], c["ap"]["retaken"], c["ap"]["rejected"]) == (2, 2, 1, 0)
    assert (c["inlet"]["xrays"], c["inlet"]["accepted"], c["inlet"]["retaken"],
            c["inlet"]["rejected"]) == (2, 1, 1, 1)


# -- drilling --------------------------------------------------------------------------
def test_no_drilling_before_ap_inlet_and_teardrop_are_accepted(wf):
    wf.select_side("left")
    refused(wf, "start_drilling", words="missing: AP, Inlet, Teardrop")
    shoot(wf, "accept")
    shoot(wf, "accept")
    refused(wf, "start_drilling", words="missing: Teardrop")
    refused(wf, "drilling_done", words="drilling has not started")
    shoot(wf, "accept")
    assert wf.side().step == "drill"
    wf.back()                                   # all accepted but not in the Drill step
    refused(wf, "start_drilling", words="go to the Drill step first")
    wf.next()
    refused(wf, "next", words="drill first")
    wf.start_drilling()
    refused(wf, "start_drilling", words="drilling already started")
    for action in ("back", "next", "retake"):
        refused(wf, action, words="drilling in progress")
    refused(wf, "select_side", "right", words="drilling in progress on the left side")
    wf.events.clear()
    wf.drilling_done()
    assert kinds(wf) == ["drilling_done", "step_changed"] and wf.side().step == "verify"
    wf.back()                                   # re-drill: alignment again
    assert wf.side().step == "drill" and wf.can("next").ok    # drilled once: may skip on
    wf.next()
    assert wf.side().step == "verify"


def test_verification_shots_take_the_selected_carm_view_and_need_a_decision(wf):
    to_drill(wf)
    assert wf.tag_for_capture() == ShotTag("left", "teardrop", "verification")
    wf.start_drilling()
    wf.capture("during")                        # a shot during drilling: verification, pending
    assert wf.can("drilling_done").ok and wf.shots["during"].status["left"] == "pending"
    wf.drilling_done()
    wf.accept()
    wf.select_view("inlet")
    assert "carm_view_selected" in kinds(wf)
    v = wf.capture("v-inlet")
    assert v.tag == ShotTag("left", "inlet", "verification")
    refused(wf, "next", words="decide on the pending shot first")
    wf.reject()
    wf.capture("v-inlet-2")
    wf.accept()
    wf.next()
    assert wf.side().step == "done" and wf.side().status == "done"
    refused(wf, "next", words="this side is done")
    refused(wf, "abandon_side", words="the left side is done")
    c = wf.counts("left")
    # hand count: teardrop 1 hunting + 1 verification ("during"); inlet 1 hunting + 2 verification
    assert (c["teardrop"]["xrays"], c["teardrop"]["verification"]) == (2, 1)
    assert (c["inlet"]["xrays"], c["inlet"]["verification"], c["inlet"]["rejected"]) == (3, 2, 1)
    assert wf.step_counts("left") == {"ap": 1, "inlet": 1, "teardrop": 1, "drill": 1, "verify": 2, "done": 0}
    wf.back()                                   # a done side can be reopened
    assert wf.side().step == "verify"


# -- sides -----------------------------------------------------------------------------
def test_switching_and_abandoning_sides(wf):
    wf.select_side("left")
    refused(wf, "select_side", "left", words="already selected")
    refused(wf, "abandon_side", "right", words="was not started")
    wf.capture("L1")
    wf.abandon_side()                           # the pending shot is rejected
    assert wf.shots["L1"].status == {"left": "rejected"} and wf.active is None
    assert kinds(wf)[-2:] == ["shot_rejected", "side_abandoned"]
    refused(wf, "select_side", "left", words="was abandoned")
    refused(wf, "abandon_side", "left", words="already abandoned")
    wf.select_side("right")
    assert wf.sides["left"].status == "abandoned" and wf.sides["right"].status == "in_progress"
    assert wf.sides["right"].step == "ap"
    r_ap = shoot(wf, "accept")
    assert wf.shots[r_ap].status == {"right": "accepted"}       # abandoned side gets no share


def test_bilateral_ap_and_inlet_are_shared_once_and_counted_under_both_sides(wf):
    wf.select_side("left")
    shoot(wf, "reject")
    ap = shoot(wf, "accept")
    inlet = shoot(wf, "accept")
    td = shoot(wf, "accept")
    assert wf.shots[ap].side_label == "both" and wf.shots[ap].shared
    assert wf.shots[td].side_label == "left"             # teardrop is one-sided
    wf.select_side("right")                              # AP and inlet already accepted there
    assert wf.side().step == "teardrop" and wf.side().accepted == {"ap": ap, "inlet": inlet}
    r = wf.counts("right")
    # hand count, right: AP 1 (the shared one), inlet 1 (shared), teardrop 0; the rejected
    # left AP shot stays left-only.
    assert (r["ap"]["xrays"], r["ap"]["accepted"], r["ap"]["shared"]) == (1, 1, 1)
    assert (r["inlet"]["xrays"], r["teardrop"]["xrays"]) == (1, 0)
    assert wf.counts("left")["ap"]["xrays"] == 2
    from engine.workflow_counts import totals
    assert totals(wf.shots.values())["xrays"] == 4        # each exposure once
    wf.retake("ap")                                       # the right side retakes its own AP
    assert wf.shots[ap].status == {"left": "accepted", "right": "retaken"}
    assert wf.sides["left"].accepted["ap"] == ap


def test_shots_in_use_are_the_accepted_the_pending_and_each_sides_latest(wf):
    wf.capture("cal1", ShotTag(None, None, "calibration"))
    wf.capture("cal2", ShotTag(None, None, "calibration"))
    wf.select_side("left")
    wf.capture("L1")
    wf.reject()
    wf.capture("L2")
    wf.capture("L3")                    # L2 superseded
    wf.accept()                         # AP: L3 (shared with the right side)
    wf.capture("L4")
    wf.accept()                         # inlet: L4
    wf.back()
    wf.capture("L5")                    # retakes L4 on the left, L5 pending
    # hand: L3 accepted (AP, both sides); L4 still the right side's inlet (shared when it was
    # accepted); L5 pending and the left's latest; cal2 the side-less latest. Out: cal1,
    # L1 (rejected), L2 (superseded).
    assert wf.shots_in_use() == ("cal2", "L3", "L4", "L5")
    wf.reject()                         # L5 rejected, but still the left side's latest shot
    assert wf.shots_in_use() == ("cal2", "L3", "L4", "L5")
    wf.capture("L6")
    wf.accept()                         # the left's inlet: L6; L5 out
    assert wf.shots_in_use() == ("cal2", "L3", "L4", "L6")
    wf.select_side("right")             # AP L3 and inlet L4 accepted there: teardrop
    wf.retake("inlet")                  # the right's inlet: L4 is nobody's any more
    wf.capture("R1")
    assert wf.shots_in_use() == ("cal2", "L3", "L6", "R1")


def test_sharing_can_be_turned_off_by_config(clock):
    cfg = Config(session=SessionConfig(share_bilateral_views=False), xray=XRay(exposure_s=0.25))
    wf = Workflow.from_config(cfg, clock=clock)
    assert wf.exposure_s == 0.25
    wf.select_side("left")
    ap = shoot(wf, "accept")
    assert wf.shots[ap].status == {"left": "accepted"} and wf.sides["right"].accepted == {}


# -- counts and timers -----------------------------------------------------------------
def test_scripted_procedure_counts_and_phase_times_match_the_hand_count(wf, clock):
    wf.select_side("left")
    clock.tick(30); shoot(wf, "reject")                       # AP 1 rejected
    clock.tick(20); shoot(wf)                                 # AP 2 ...
    clock.tick(5); shoot(wf, "accept")                        # ... superseded by AP 3, accepted
    clock.tick(40); shoot(wf, "accept")                       # inlet 1 accepted
    clock.tick(10); wf.back()                                 # (teardrop hunted 10 s) review inlet
    clock.tick(100); wf.next()
    clock.tick(25); shoot(wf, "reject")                       # teardrop 1 rejected
    clock.tick(15); shoot(wf, "accept")                       # teardrop 2 accepted
    clock.tick(60); wf.start_drilling()                       # alignment 60 s
    clock.tick(90); wf.drilling_done()                        # drilling 90 s
    clock.tick(20); shoot(wf, "accept")                       # verification (teardrop)
    wf.select_view("ap")
    clock.tick(10); shoot(wf, "accept")                       # verification (AP)
    wf.next()
    clock.tick(1000)                                          # done: no timer runs
    s = wf.summary("left")
    # hand count, left: AP 3 + 1 verification = 4 (accepted 2, rejected 2 of which 1
    # superseded); inlet 1; teardrop 2 + 1 verification = 3. Total 8 = 4 + 1 + 3.
    v = s["views"]
    assert (v["ap"]["xrays"], v["ap"]["accepted"], v["ap"]["rejected"], v["ap"]["superseded"],
            v["ap"]["verification"]) == (4, 2, 2, 1, 1)
    assert (v["inlet"]["xrays"], v["inlet"]["accepted"], v["inlet"]["rejected"]) == (1, 1, 0)
    assert (v["teardrop"]["xrays"], v["teardrop"]["accepted"], v["teardrop"]["rejected"],
            v["teardrop"]["verification"]) == (3, 2, 1, 1)
    assert all(c["xrays"] == c["accepted"] + c["rejected"] + c["pending"] for c in v.values())
    assert s["total_xrays"] == 8 and s["fluoro_time_s_estimated"] == pytest.approx(0.8)
    # hand count of time: hunting AP 30+20+5 = 55; inlet 40; teardrop 10 (before going back)
    # + 25 + 15 = 50 (the 100 s reviewing the accepted inlet do not count); alignment 60;
    # drilling 90; verification 20+10 = 30; total 325.
    assert s["phase_times_s"] == {"hunting_ap": 55, "hunting_inlet": 40, "hunting_teardrop": 50,
                                  "alignment": 60, "drilling": 90, "verification": 30}
    assert s["total_time_s"] == 325 and s["status"] == "done"
    r = wf.summary("right")
    # hand count, right: the shared AP (AP 3) and inlet 1; nothing else, no time
    assert (r["views"]["ap"]["xrays"], r["views"]["inlet"]["xrays"], r["total_xrays"]) == (1, 1, 2)
    assert r["total_time_s"] == 0 and r["status"] == "not_started"


def test_running_phase_counts_up_to_now_and_stops_when_switching_sides(wf, clock):
    wf.select_side("left")
    clock.tick(12)
    assert wf.phase_times("left")["hunting_ap"] == 12
    assert wf.phase_times("left", now=20)["hunting_ap"] == 20
    shoot(wf, "accept")
    clock.tick(3)
    wf.select_side("right")                      # left's inlet timer stops
    clock.tick(50)
    assert wf.phase_times("left")["hunting_inlet"] == 3
    assert wf.phase_times("right")["hunting_ap"] == 0        # shared AP: right hunts inlet
    assert wf.phase_times("right")["hunting_inlet"] == 50
    assert set(wf.phase_times("left")) == set(PHASES)


def test_allowed_actions_agree_with_the_actions(wf):
    """Walk the machine: every action allowed_actions() enables runs; every other refuses."""
    import random
    rng = random.Random(1)
    for _ in range(300):
        allowed = wf.allowed_actions()
        for key, (ok, reason) in allowed.items():
            assert ok == (reason == ""), key
        # the bare select_side entry says whether the side switch is enabled at all
        assert allowed["select_side"].ok == any(allowed[f"select_side:{s}"].ok for s in ("left", "right"))
        key = rng.choice(sorted(k for k in allowed if k != "select_side"))
        action, _, arg = key.partition(":")
        if action == "capture":
            wf.capture(new_id())
        elif allowed[key].ok:
            wf.do(action, arg or None)
        else:
            with pytest.raises(WorkflowError):
                wf.do(action, arg or None)
    for side in ("left", "right"):
        for c in wf.counts(side).values():
            assert c["xrays"] == c["accepted"] + c["rejected"] + c["pending"]


def test_every_transition_kind_is_emitted_in_a_full_run(wf):
    wf.capture("cal", ShotTag(None, None, "calibration"))
    to_drill(wf)
    wf.start_drilling()
    wf.drilling_done()
    wf.select_view("ap")
    wf.capture("v1")
    wf.capture("v2")
    wf.reject()
    wf.retake("teardrop")
    wf.select_side("right")
    wf.abandon_side("right")
    seen = {e.kind for e in wf.events}
    assert seen == {"shot_captured", "shot_accepted", "shot_shared", "step_changed", "side_selected",
                    "drilling_started", "drilling_done", "carm_view_selected", "shot_superseded",
                    "shot_rejected", "view_retaken", "side_abandoned"}
    assert all(isinstance(e.t, float) for e in wf.events)
