"""Planning in the running stack (engine/procedure_planning.py, no Qt; 2 mm phantom): the
automatic plan reaches the designed corridor, a Slicer file (RAS) loads in LPS, clicks on the
reformatted slices move the plan to the clicked point, every change is journaled, read by
guidance, the side check and the simulated OR, restored on resume; the exports open with
Slicer's conventions."""

import dataclasses
import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from engine.config import load_config
from engine.ct.source import load_configured_ct
from engine.markups import MARKUPS_SCHEMA, read_line
from engine.procedure_events import GuidanceEvent
from engine.plan_events import PlanEvent, PlanExportEvent, PlanProgressEvent, PlanSlicesEvent
from engine.stack import build_stack

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def cfg_ct():
    cfg = load_config(ROOT / "config" / "default.yaml")
    cfg = dataclasses.replace(cfg, ct=dataclasses.replace(cfg.ct, phantom_voxel_mm=2.0),
                              xray=dataclasses.replace(cfg.xray, image_px=256),
                              drr=dataclasses.replace(cfg.drr, preview_px=64))
    return cfg, load_configured_ct(cfg)


class Running:
    def __init__(self, cfg, ct, folder, resume=False):
        cfg = dataclasses.replace(cfg, session=dataclasses.replace(cfg.session, folder=str(folder.parent),
                                                                   min_free_gb=0.0))
        self.stack = build_stack(cfg, folder, ct=ct, resume=resume)
        self.events, self.cv = [], threading.Condition()
        self.stack.procedure.subscribe(self._keep)
        self.stack.start()

    def _keep(self, ev):
        with self.cv:
            self.events.append(ev)
            self.cv.notify_all()

    def do(self, action, arg=None):
        p = self.stack.procedure
        p.do(action, arg)
        assert p.wait_until_idle(30) and p.planning.wait_until_idle(60) and p.wait_until_idle(30)

    def wait_for(self, pred, timeout=30.0):
        deadline = time.monotonic() + timeout
        with self.cv:
            while not any(pred(e) for e in self.events):
                left = deadline - time.monotonic()
                assert left > 0, "no such event"
                self.cv.wait(left)
            return [e for e in self.events if pred(e)][-1]

    def done(self, task):
        return self.wait_for(lambda e: isinstance(e, PlanProgressEvent) and e.task == task and e.done)

    def journal(self):
        lines = (self.stack.session.folder / "journal.jsonl").read_text().splitlines()
        return [r for r in map(json.loads, lines) if r["type"] == "plan"]


@pytest.fixture
def running(cfg_ct, tmp_path):
    cfg, ct = cfg_ct
    r = Running(cfg, ct, tmp_path / "sessions" / "s1")
    yield r
    r.stack.stop()


@pytest.mark.parametrize("side", ["left", "right"])
def test_automatic_plan_in_the_running_stack(running, cfg_ct, side):
    designed = cfg_ct[1].plans[side]["clearance_mm"]
    first = running.wait_for(lambda e: isinstance(e, PlanEvent) and e.side == side)
    assert first.source == "phantom" and first.version == 0
    running.do("plan_auto", side)
    done = running.done("auto")
    assert done.ok and done.result["clearance_mm"] >= designed - 1.0, done.text
    steps = [e.fraction for e in running.events if isinstance(e, PlanProgressEvent) and e.task == "auto"]
    assert steps == sorted(steps) and len(steps) >= 5                # progress, in order
    ev = running.wait_for(lambda e: isinstance(e, PlanEvent) and e.side == side and e.source == "auto"
                          and e.diameters_mm is not None)
    assert ev.version == 1 and ev.clearance_mm >= designed - 1.0
    assert ev.diameters_mm["90"] == pytest.approx(2 * ev.clearance_mm, abs=0.02)   # the Assessor's
    assert 30 - 1e-6 <= ev.lateral_deg <= 40 + 1e-6 and 20 - 1e-6 <= ev.caudal_deg <= 30 + 1e-6
    rec = running.journal()[-1]
    assert rec["side"] == side and rec["source"] == "auto" and rec["clearance_mm"] == pytest.approx(ev.clearance_mm,
                                                                                                     abs=1e-3)
    # the readers use the new plan: guidance (the teardrop runs along it), the simulated OR
    p = running.stack.procedure
    assert np.allclose(p.guidance.plans[side]["entry"], ev.entry)
    assert np.allclose(running.stack.sim.plans[side]["entry"], ev.entry)
    others = {s: running.stack.plans.get(s).entry[0] for s in ("left", "right")}
    assert p.live.midline == pytest.approx((others["left"] + others["right"]) / 2)
    # the teardrop target now looks down the new plan: its principal ray along it, through its midpoint
    d = (ev.target - ev.entry) / np.linalg.norm(ev.target - ev.entry)
    mid = (ev.entry + ev.target) / 2
    for _ in range(3):          # the procedure's heartbeat may reset the target meanwhile: try again
        n = len(running.events)
        p.guidance.update(side, "teardrop", {}, {})                # as the teardrop step does
        g = [e for e in running.events[n:] if isinstance(e, GuidanceEvent) and e.view == "teardrop"
             and e.status == "ok"]
        if g:
            break
    T = np.asarray(g[-1].T_pre_source_target)
    ray, src = T[:3, 2], T[:3, 3]
    assert abs(ray @ d) > 0.9999
    assert np.linalg.norm(np.cross(mid - src, ray)) < 1.0


def test_load_pick_refusals_export_and_resume(running, cfg_ct, tmp_path):
    r = running
    # a Slicer file in RAS: the plan is in LPS (x and y negated)
    entry, target = np.array([28.0, 42.0, 35.0]), np.array([78.0, -30.0, -13.0])
    doc = {"@schema": MARKUPS_SCHEMA, "markups": [{"type": "Line", "coordinateSystem": "RAS", "controlPoints": [
        {"label": "target", "position": list(target * [-1, -1, 1])},
        {"label": "entry", "position": list(entry * [-1, -1, 1])}]}]}
    f = tmp_path / "from_slicer.mrk.json"
    f.write_text(json.dumps(doc))
    r.do("plan_load", {"side": "left", "path": str(f)})
    assert r.done("load").ok
    left = r.stack.plans.get("left")
    assert np.allclose(left.entry, entry) and np.allclose(left.target, target) and left.source == "file"
    assert left.details["file"] == str(f) and left.clearance_mm is not None
    # a bad file: one line, nothing changed
    f.write_text("{ not json")
    with r.cv:
        r.events.clear()
    r.do("plan_load", {"side": "left", "path": str(f)})
    bad = r.done("load")
    assert not bad.ok and "not JSON" in bad.text and "\n" not in bad.text
    assert r.stack.plans.get("left").version == left.version

    # pick: the slices through the plan; a click on the 60 mm mark makes that point the entry
    r.do("plan_slices", {"side": "left"})
    sl = r.wait_for(lambda e: isinstance(e, PlanSlicesEvent) and e.side == "left")
    assert sl.plan_version == left.version and [s.name for s in sl.slices] == ["axial-oblique", "sagittal-oblique"]
    u, v = sl.slices[0].marks["60"]
    r.do("plan_pick", {"side": "left", "point": "entry", "slice": "axial-oblique", "u": u, "v": v,
                       "slices_id": sl.slices_id})
    assert r.done("pick").ok
    picked = r.stack.plans.get("left")
    d = (target - entry) / np.linalg.norm(target - entry)
    assert np.allclose(picked.entry, entry + 60 * d, atol=1e-6) and np.allclose(picked.target, target)
    assert picked.source == "picked"
    newer = r.wait_for(lambda e: isinstance(e, PlanSlicesEvent) and e.side == "left" and e.slices_id > sl.slices_id)
    assert newer.plan_version == picked.version                   # the slices follow the plan
    r.do("plan_pick", {"side": "left", "point": "target", "slice": "axial-oblique", "u": 1, "v": 1,
                       "slices_id": sl.slices_id})                # clicked on the old slices
    assert "slices changed" in r.done("pick").text and r.stack.plans.get("left").version == picked.version

    # export: the plans, and an achieved trajectory once one is journaled
    session = r.stack.session
    session.record_assessment("left", {"60": 9.0, "90": 7.5}, "achieved",
                              {"entry_mm": [30.0, 41.0, 34.0], "direction": list(d)})
    out = tmp_path / "export"
    r.do("export_plans", str(out))
    ex = r.wait_for(lambda e: isinstance(e, PlanExportEvent))
    assert ex.error is None and sorted(Path(p).name for p in ex.paths) == [
        "achieved_left.mrk.json", "plan_left.mrk.json", "plan_right.mrk.json"]
    p0, p1, facts = read_line(out / "plan_left.mrk.json")
    assert facts["labels"] == ["entry", "target"] and np.allclose(p0, picked.entry) and np.allclose(p1, target)
    a0, a1, facts = read_line(out / "achieved_left.mrk.json")
    assert facts["labels"] == ["entry", "tip"] and np.allclose(a0, [30, 41, 34])
    assert np.allclose(a1 - a0, 90.0 * d)
    r.do("export_plans", None)                                    # default: the session folder
    assert (session.folder / "plan_left.mrk.json").is_file()
    assert [x["source"] for x in r.journal()] == ["file", "picked"]

    # resume: the session's last plan, not the CT's
    folder = session.folder
    r.stack.stop()
    again = Running(cfg_ct[0], cfg_ct[1], folder, resume=True)
    try:
        left = again.stack.plans.get("left")
        assert left.source == "picked" and np.allclose(left.entry, picked.entry) and left.details["resumed"]
        assert again.stack.plans.get("right").source == "phantom"
        ev = again.wait_for(lambda e: isinstance(e, PlanEvent) and e.side == "left")
        assert np.allclose(ev.entry, picked.entry)
        assert np.allclose(again.stack.procedure.guidance.plans["left"]["entry"], picked.entry)
    finally:
        again.stack.stop()


def test_refusals_without_a_side_or_a_seed(running):
    r = running
    r.do("plan_auto", "middle")
    assert "side must be" in r.done("auto").text
    r.do("plan_pick", {"side": "right", "point": "entry", "slice": "axial-oblique", "u": 1, "v": 1, "slices_id": 99})
    assert not r.done("pick").ok


def test_a_ct_without_plans_first_click_then_automatic_from_it(cfg_ct, tmp_path):
    """Another CT than the phantom (no plans, no design seed): the automatic plan waits for
    a plan to start from; the slices run along a default S2AI axis from the CT's centre and
    the first click makes the plan; an automatic plan from a rough entry finds the corridor."""
    from engine.ct.source import LoadedCT
    from engine.ct.volume import Volume
    from engine.planning import trajectory_angles

    cfg, ct = cfg_ct
    designed = ct.plans["left"]
    other = LoadedCT(Volume(ct.volume.hu, ct.volume.affine, {"format": "nifti"}), None, "a CT", ct.registration)
    r = Running(cfg, other, tmp_path / "sessions" / "s2")
    try:
        assert r.stack.plans.get("left") is None
        r.do("plan_auto", "left")
        assert "no entry to start from" in r.done("auto").text
        r.do("plan_slices", {"side": "left"})
        sl = r.wait_for(lambda e: isinstance(e, PlanSlicesEvent) and e.side == "left")
        assert sl.provisional
        u, v = sl.slices[1].marks["entry"]                       # the CT's centre
        r.do("plan_pick", {"side": "left", "point": "entry", "slice": "sagittal-oblique", "u": u, "v": v,
                           "slices_id": sl.slices_id})
        plan = r.stack.plans.get("left")
        assert np.allclose(plan.entry, ct.volume.center_lps(), atol=1e-6) and plan.length_mm == pytest.approx(100)
        assert trajectory_angles(plan.entry, plan.target) == pytest.approx((35.0, 25.0))
        rough = np.add(designed["entry"], [3.0, 0.0, -3.0])      # 4 mm off the designed entry
        r.do("plan_set", {"side": "left", "entry": list(rough), "target": designed["target"]})
        r.do("plan_auto", "left")
        done = r.done("auto")
        assert done.ok and done.result["clearance_mm"] >= designed["clearance_mm"] - 1.0, done.text
        assert [x["source"] for x in r.journal()] == ["picked", "script", "auto"]
    finally:
        r.stack.stop()


def test_without_a_distance_map_plans_are_set_unassessed_and_auto_says_why(monkeypatch):
    """The worker alone, its assessor never built (a CT whose map failed): a set plan is
    kept without clearance or diameters; the automatic plan refuses with the reason."""
    from types import SimpleNamespace

    import engine.procedure_planning as pp
    from engine.ct.volume import Volume
    from engine.plan_state import CurrentPlans

    monkeypatch.setattr(pp, "WAIT_FOR_MAP_S", 0.3)
    ct = SimpleNamespace(volume=Volume(np.zeros((8, 8, 8), np.float32), np.eye(4), {"format": "phantom"}), plans=None)
    owner = CurrentPlans.from_loaded(ct)
    got = []
    svc = pp.PlanningService(ct, owner, got.append, lambda timeout: None)
    svc.start()
    try:
        svc.do("plan_set", {"side": "left", "entry": [1, 2, 3], "target": [1, -90, 3]})
        svc.do("plan_auto", "left")
        assert svc.wait_until_idle(10)
    finally:
        assert svc.stop()
    plan = owner.get("left")
    assert plan.source == "script" and plan.clearance_mm is None and "max_safe_diameter_mm" not in plan.details
    ev = [e for e in got if isinstance(e, PlanEvent) and e.side == "left" and e.known][-1]
    assert ev.diameters_mm is None and ev.clearance_mm is None and ev.length_mm == pytest.approx(92.0)
    auto = [e for e in got if isinstance(e, PlanProgressEvent) and e.task == "auto" and e.done][-1]
    assert not auto.ok and "distance map is not built" in auto.text
    waits = [e for e in got if isinstance(e, PlanProgressEvent) and "waiting for the CT's distance map" in e.text]
    assert len(waits) == 2                                          # said for each task that waited
