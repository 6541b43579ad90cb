"""The live predicted outcome (engine/procedure_assessment.py): the verdict's thresholds on an
analytic bone tube, the worker (latest wins, never blocking the engine thread, one event per
lost-tracking streak, off outside the drill step), the overlay's colour, and the predicted /
achieved diameters journaled and reported."""

import threading
import time
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from engine.assessment import Assessor, MaskParams, build_distance_map
from engine.procedure_assessment import LiveAssessment, verdict
from engine.config import AssessmentConfig
from engine.events import ToolPoseEvent
from engine.ct.volume import Volume
from engine.procedure_events import AssessmentEvent

R, HALF = 6.0, 55.0                 # a bone tube along z: radius 6, 2 mm cortex, z in [-55, 55]
CORE = R - 2.0                      # 4 mm: a centred axis has 8 mm of safe diameter
AXIS = np.array([0.0, 0.0, 1.0])
SIDEWAYS = np.array([1.0, 0.0, 0.0])


def tube_ct(sp=0.5) -> Volume:
    """The capped tube at 0.5 mm voxels, each voxel given its partial volume (a one-voxel
    ramp across the surface), 1400 HU cortex over 300 HU core in 40 HU tissue."""
    x = np.arange(-12.0, 12.0 + 1e-9, sp)
    z = np.arange(-HALF - 6.0, HALF + 6.0 + 1e-9, sp)
    X, Y, Z = np.meshgrid(x, x, z, indexing="ij")
    sdf = np.maximum(np.hypot(X, Y) - R, np.abs(Z) - HALF)
    frac = np.clip(0.5 - sdf / sp, 0.0, 1.0)
    hu = 40.0 + frac * (np.where(sdf > -2.0, 1400.0, 300.0) - 40.0)
    aff = np.diag([sp, sp, sp, 1.0])
    aff[:3, 3] = [x[0], x[0], z[0]]
    return Volume(hu.astype(np.float32), aff)


@pytest.fixture(scope="module")
def tube_assessor():
    return Assessor(build_distance_map(tube_ct(), MaskParams(), threads=2))


def perpendicular(_):
    return SIDEWAYS


def axis_at(rho):
    """A screw parallel to the tube's axis, ``rho`` mm off it, entering at the cap."""
    return -HALF * AXIS + rho * SIDEWAYS, AXIS


@pytest.mark.parametrize("rho, planned, expected", [
    (0.0, 6.0, "ok"),         # 8 mm safe >= 6 + 1
    (0.0, 7.5, "tight"),      # 8 mm safe < 7.5 + 1
    (1.0, 7.5, "tight"),      # 6 mm safe; the 7.5 mm screw's radius 3.75 <= 3 + 2 mm to the outer surface
    (3.0, 7.5, "breach"),     # 1 mm to the inner face + 2 mm cortex = 3 < 3.75: it leaves the bone
])
def test_verdict_thresholds_on_the_analytic_tube(tube_assessor, rho, planned, expected):
    entry, n = axis_at(rho)
    a = tube_assessor.assess_axis(entry, n)
    r90 = a.results[-1]
    assert abs(r90.max_safe_diameter_mm - 2 * max(0.0, CORE - rho)) <= 0.5
    cfg = replace(AssessmentConfig(), planned_screw_diameter_mm=planned)
    assert verdict(a, cfg) == expected


class Sink:
    def __init__(self):
        self.events, self.cv = [], threading.Condition()

    def __call__(self, ev):
        with self.cv:
            self.events.append(ev)
            self.cv.notify_all()

    def wait_for(self, pred, timeout=5.0):
        deadline = time.monotonic() + timeout
        with self.cv:
            while not any(pred(e) for e in self.events):
                left = deadline - time.monotonic()
                assert left > 0, [(e.kind, e.status) for e in self.events]
                self.cv.wait(left)
            return [e for e in self.events if pred(e)]


class Cfg:
    """The parts of Config the live assessment reads."""

    assessment = replace(AssessmentConfig(), planned_screw_diameter_mm=6.0)

    class threads:
        numba = 2


def pose(t, tip, axis):
    ro = lambda v: None if v is None else np.asarray(v, float)   # noqa: E731
    return ToolPoseEvent(t, tip is not None, None, None, ro(tip), ro(axis), None)


def test_the_worker_assesses_the_newest_pose_and_never_blocks(tube_assessor):
    sink = Sink()
    live = LiveAssessment(Cfg, None, sink, assessor=tube_assessor)
    live.start()
    try:
        tip = -HALF * AXIS - 30.0 * AXIS          # 30 mm before the cap, on the axis, pointing in
        live.on_event(pose(1.0, tip, AXIS))
        time.sleep(0.2)
        assert not sink.events                    # not in the drill step: nothing assessed
        live.set_active("left")
        t0 = time.perf_counter()
        for k in range(200):                      # a burst faster than any tracker
            live.on_event(pose(2.0 + k * 1e-3, tip, AXIS))
        burst_ms = (time.perf_counter() - t0) * 1e3
        ev = sink.wait_for(lambda e: e.kind == "live" and e.status == "ok" and e.t_pose == pytest.approx(2.199))[0]
        assert burst_ms < 50, burst_ms            # the engine thread only hands the pose over
        assert live.dropped > 0 and live.assessed < 200
        assert np.linalg.norm(ev.entry_pre - (-HALF * AXIS)) < 0.6          # the cap
        assert abs(ev.diameters_mm["90"] - 2 * CORE) <= 0.5 and ev.verdict == "ok" and ev.colour == "green"
        assert 20.0 <= ev.narrowest_depth_mm["60"] <= 60.0 and ev.side == "left"
        assert live.latest() is ev
        for k in range(3):                        # lost: said once for the streak
            live.on_event(pose(3.0 + k, None, None))
        sink.wait_for(lambda e: e.status == "not_tracked")
        time.sleep(0.1)
        assert len([e for e in sink.events if e.status == "not_tracked"]) == 1
        live.on_event(pose(4.0, tip + 200.0 * perpendicular(AXIS), AXIS))   # beside the tube: no bone ahead
        assert sink.wait_for(lambda e: e.status == "no_bone")[0].verdict is None
        live.set_active(None)
        assert sink.events[-1].status == "off" and live.latest() is None
    finally:
        assert live.stop()


def test_a_synchronous_assessment_is_published_and_waits_for_the_map(tube_assessor):
    sink = Sink()
    live = LiveAssessment(Cfg, None, sink, assessor=tube_assessor)
    entry, n = axis_at(1.0)
    ev = live.assess("right", "achieved", entry + 60.0 * n, n, 5.0)     # a tip 60 mm in: drilled
    assert ev.status == "ok" and sink.events == [ev] and ev.kind == "achieved"
    assert np.linalg.norm(ev.entry_pre - entry) < 0.6                  # found behind the tip
    assert abs(ev.diameters_mm["60"] - 6.0) <= 0.5 and ev.verdict == "tight"
    not_built = LiveAssessment(Cfg, None, sink)                        # never started: no map
    assert not_built.assess("right", "achieved", entry, n, 5.0, wait_s=0.01).status == "not_ready"


def test_the_overlay_event_carries_the_verdict(cfg):
    from engine.procedure_live import LiveView

    out = []
    lv = LiveView(cfg, 0.0, out.append)
    lv.verdict_source = lambda: AssessmentEvent(0.0, "left", "live", "ok", verdict="tight", colour="amber")
    lv.set_view("left", {})                      # the view changed: an overlay event (nothing in view)
    assert (out[-1].verdict, out[-1].colour) == ("tight", "amber")


def test_predicted_and_achieved_are_journaled_replayed_and_reported(tmp_path, cfg, clock, check_schema):
    from engine.report import build_report, format_csv, format_text
    from engine.session import Session

    s = Session.create(tmp_path / "s", cfg, clock=clock, disk_usage=lambda p: SimpleNamespace(free=10 ** 12))
    s.do("select_side", "left")
    s.record_assessment("left", {"60": 9.1, "90": 8.4}, kind="predicted", details={"verdict": "ok"})
    s.record_assessment("left", {"60": 8.7, "90": 7.9})
    s._write({"type": "assessment", "side": "right", "max_safe_diameter_mm": {"60": 5.0}})   # an old record
    with pytest.raises(ValueError, match="kind"):
        s.record_assessment("left", {"60": 1.0}, kind="guessed")
    s.close()
    r = Session.open(tmp_path / "s", readonly=True)
    assert r.assessments == {"left": {"60": 8.7, "90": 7.9}, "right": {"60": 5.0}}
    assert r.predicted_assessments == {"left": {"60": 9.1, "90": 8.4}}
    rep = build_report(r)
    check_schema(rep, "report")
    left = rep["sides"]["left"]
    assert left["max_safe_diameter_mm"] == {"60": 8.7, "90": 7.9}
    assert left["predicted_safe_diameter_mm"] == {"60": 9.1, "90": 8.4}
    text = format_text(rep)
    assert "8.70 mm" in text and "7.90 mm" in text and "predicted at Start drilling 9.10 mm" in text
    assert "9.1,8.4" in format_csv(rep).splitlines()[1]
