"""The engine thread on simulated time: events, latest-wins preview, frozen states, errors, clean stop."""

import dataclasses
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from engine.config import load_config
from engine.events import ErrorEvent, PreviewFrameEvent, PreviewRequestEvent, PreviewStatusEvent, ToolPoseEvent, TrackingEvent
from engine.geometry import RigidTransform, pose_distance
from engine.runtime import Engine
from engine.tracking.sim_or import SimOR
from engine.tracking.source import PoseSample, TrackingSource

ROOT = Path(__file__).resolve().parents[2]
_DEMO = load_config(ROOT / "config" / "default.yaml")
# the engine alone, with the registration the demo config knows (the demo's own is found in the
# CT's reference frame when the CT loads: registration.state markers, tested with the stack)
CFG = dataclasses.replace(_DEMO, registration=dataclasses.replace(_DEMO.registration, state="known"))


class Clock:
    def __init__(self):
        self.t = 50.0

    def __call__(self):
        return self.t


class Events:
    """A thread-safe event log (callbacks arrive on the engine thread)."""

    def __init__(self):
        self.lock = threading.Lock()
        self.items = []

    def __call__(self, ev):
        with self.lock:
            self.items.append(ev)

    def of(self, cls):
        with self.lock:
            return [e for e in self.items if isinstance(e, cls)]

    def status(self):
        s = self.of(PreviewStatusEvent)
        return s[-1].status if s else None


def flat(T, still):
    return np.zeros((4, 4), np.float32) + (1.0 if still else 0.0)


@pytest.fixture
def rig():
    """Start an engine on a SimOR with a steppable clock; always stopped afterwards."""
    made = []

    def make(cfg=CFG, renderer=flat, source=None, **kw):
        clock = Clock()
        sim = source or SimOR(cfg, clock=clock)
        if source is not None:
            source.clock = clock
        eng = Engine.from_config(cfg, sim, renderer=renderer, clock=clock, poll_s=0.002, **kw)
        ev = Events()
        eng.subscribe(ev)
        eng.start()
        made.append(eng)

        def step(seconds, dt=0.02):
            for _ in range(int(round(seconds / dt))):
                clock.t += dt
                assert eng.wait_until_idle(2.0)
        return eng, sim, ev, step

    yield make
    for eng in made:
        eng.stop()


def test_stop_joins_within_2_s(rig):
    eng, sim, ev, step = rig()
    step(0.1)
    t0 = time.monotonic()
    assert eng.stop() is True
    assert time.monotonic() - t0 < 2.0
    assert not any(t.name in ("engine", "preview-render") for t in threading.enumerate())


def test_live_preview_renders_the_tracked_pose_and_events_are_immutable(rig):
    eng, sim, ev, step = rig()
    step(0.1)
    assert ev.status() == "live"
    tr = ev.of(TrackingEvent)[-1]
    assert set(tr.markers) == {"carm", "patient", "tool"} and tr.markers["carm"].state == "ok"
    frames, reqs = ev.of(PreviewFrameEvent), {r.request_id: r for r in ev.of(PreviewRequestEvent)}
    assert frames and not frames[-1].image.flags.writeable and not tr.markers["carm"].T.flags.writeable
    f = frames[-1]
    assert np.array_equal(f.T_pre_source, reqs[f.request_id].T_pre_source)
    believed = sim.T_S_Pre().inverse() @ sim.believed_T_S_Source()
    mm, deg = pose_distance(believed, type(believed)(f.T_pre_source))
    assert mm < 3.0 and deg < 0.3                               # tracker noise only
    tool = ev.of(ToolPoseEvent)[-1]
    assert tool.live
    # the tool in the CT and on the live source, against the simulator's noise-free poses
    mm, deg = pose_distance(sim.T_S_Pre().inverse() @ sim.T_S_T(), RigidTransform(tool.T_pre_T))
    assert mm < 3.0 and deg < 0.3
    mm, deg = pose_distance(sim.T_S_T().inverse() @ sim.believed_T_S_Source(), RigidTransform(tool.T_T_source))
    assert mm < 3.0 and deg < 0.3                               # two markers and a ~1 m lever


def test_one_still_frame_at_rest_and_coarse_frames_while_moving(rig):
    eng, sim, ev, step = rig()
    step(0.6)
    stills = [f for f in ev.of(PreviewFrameEvent) if f.still]
    assert len(stills) == 1                                     # tracker noise alone is not motion
    n = len(ev.of(PreviewRequestEvent))
    for _ in range(10):
        sim.move_carm(orbital=0.5)
        step(0.02)
    moving = ev.of(PreviewRequestEvent)[n:]
    assert moving and not any(r.still for r in moving[:5])
    step(0.6)
    stills = [f for f in ev.of(PreviewFrameEvent) if f.still]
    assert len(stills) == 2
    # The second still shows where the C-arm came to rest (the simulator's own noise-free
    # chain is the oracle), and it is the first one turned by the ten 0.5 deg orbital steps.
    believed = sim.T_S_Pre().inverse() @ sim.believed_T_S_Source()
    mm, deg = pose_distance(believed, RigidTransform(stills[-1].T_pre_source))
    assert mm < 3.0 and deg < 0.3                               # tracker noise only
    _, turned = pose_distance(RigidTransform(stills[0].T_pre_source), RigidTransform(stills[-1].T_pre_source))
    assert abs(turned - 5.0) < 0.3


def test_frozen_when_a_marker_is_lost_and_nothing_old_is_rendered(rig):
    eng, sim, ev, step = rig()
    step(0.1)
    sim.set_visible(CFG.markers.carm, False)
    step(0.1)
    assert ev.status() == "frozen" and "carm marker lost" in ev.of(PreviewStatusEvent)[-1].reason
    n = len(ev.of(PreviewRequestEvent))
    step(0.3)
    assert len(ev.of(PreviewRequestEvent)) == n
    assert ev.of(TrackingEvent)[-1].markers["carm"].T is None
    sim.set_visible(CFG.markers.carm, True)
    step(0.1)
    assert ev.status() == "live" and len(ev.of(PreviewRequestEvent)) > n


class Stub(TrackingSource):
    """A source tests feed by hand; ``fail`` makes poll raise."""

    def __init__(self):
        super().__init__()
        self.q, self.fail, self.clock = [], None, None

    def start(self):
        pass

    def stop(self):
        pass

    def feed(self):
        sim = SimOR(CFG, clock=self.clock)
        t = self.clock()
        poses = {CFG.markers.carm: sim._T_S_C(), CFG.markers.patient: sim.T_S_P(), CFG.markers.tool: sim.T_S_T()}
        self.q += [PoseSample(m, T, t, True) for m, T in poses.items()]

    def poll(self):
        if self.fail:
            raise self.fail
        out, self.q = self.q, []
        return out


def test_stale_markers_freeze_the_preview(rig):
    stub = Stub()
    eng, _, ev, step = rig(source=stub)
    stub.feed()
    step(0.02)
    assert ev.status() == "live"
    step(0.6)                                                   # no updates for > 0.5 s
    assert ev.status() == "frozen" and "stale" in ev.of(PreviewStatusEvent)[-1].reason


def test_a_failing_source_becomes_an_error_event_and_the_thread_lives_on(rig):
    stub = Stub()
    eng, _, ev, step = rig(source=stub)
    stub.fail = OSError("tracker unplugged")
    step(0.1)
    errs = ev.of(ErrorEvent)
    assert len(errs) == 1 and errs[0].where == "source" and "unplugged" in errs[0].message
    assert ev.status() == "error"
    stub.fail = None
    stub.feed()
    step(0.6)
    assert ev.status() == "live" and eng._thread.is_alive()


def test_a_failing_renderer_becomes_an_error_event(rig):
    def broken(T, still):
        raise RuntimeError("GPU fell over")
    eng, sim, ev, step = rig(renderer=broken)
    step(0.2)
    errs = ev.of(ErrorEvent)
    assert errs and errs[0].where == "renderer" and "GPU fell over" in errs[0].message
    assert ev.status() == "error" and len(errs) == 1            # said once per failure streak
    n = len(ev.of(TrackingEvent))
    step(0.1)
    assert len(ev.of(TrackingEvent)) > n                        # tracking goes on


def gated_renderer():
    """A renderer that blocks until ``gate`` is set; ``started`` tells when a render began."""
    gate, started = threading.Event(), threading.Event()

    def slow(T, still):
        started.set()
        gate.wait(5)
        return flat(T, still)
    return slow, gate, started


def test_latest_wins_a_new_pose_supersedes_a_render_not_started(rig):
    slow, gate, started = gated_renderer()
    eng, sim, ev, step = rig(renderer=slow)
    eng.clock.t += 0.02
    assert started.wait(2)
    for _ in range(6):                                          # move while the first render blocks
        sim.move_carm(angular=1.0)
        eng.clock.t += 0.02
        time.sleep(0.02)
    gate.set()
    assert eng.wait_until_idle(3)
    frames, reqs = ev.of(PreviewFrameEvent), ev.of(PreviewRequestEvent)
    moving = [f for f in frames if not f.still]
    assert len(moving) == 2 and eng._worker.superseded >= 3    # the first, then only the newest
    assert moving[-1].request_id == max(r.request_id for r in reqs if not r.still)


def test_no_registration_means_no_preview_but_the_tool_is_tracked(rig):
    cfg = dataclasses.replace(CFG, registration=dataclasses.replace(CFG.registration, state="unknown"))
    eng, sim, ev, step = rig(cfg=cfg)
    step(0.1)
    assert ev.status() == "no_registration" and not ev.of(PreviewRequestEvent)
    tool = ev.of(ToolPoseEvent)[-1]
    assert tool.live and tool.T_pre_T is None and tool.tip_pre is None      # no CT pose without T_P_Pre
    mm, deg = pose_distance(sim.T_S_T(), RigidTransform(tool.T_S_T))         # but the tool is tracked
    assert mm < 1.0 and deg < 0.3
    mm, deg = pose_distance(sim.T_S_T().inverse() @ sim.believed_T_S_Source(), RigidTransform(tool.T_T_source))
    assert mm < 3.0 and deg < 0.3
    eng.set_registration(CFG.registration.T_P_Pre)
    step(0.1)
    assert ev.status() == "live" and ev.of(PreviewFrameEvent)


def test_tool_tip_in_ct_follows_the_cannula(rig):
    eng, sim, ev, step = rig()
    entry = np.array([40.0, 70.0, -30.0])
    sim.set_tool_pose(entry, [0.3, -0.9, -0.3])
    step(0.1)
    tool = ev.of(ToolPoseEvent)[-1]
    assert np.linalg.norm(tool.tip_pre - entry) < 2.0            # marker noise at a 250 mm lever
    # the drilling axis in the CT is the direction the cannula was put along
    wanted = np.array([0.3, -0.9, -0.3]) / np.linalg.norm([0.3, -0.9, -0.3])
    assert abs(np.linalg.norm(tool.axis_pre) - 1.0) < 1e-9
    assert np.degrees(np.arccos(np.clip(tool.axis_pre @ wanted, -1.0, 1.0))) < 0.5


def test_a_bad_subscriber_is_reported_to_the_others(rig):
    eng, sim, ev, step = rig()
    calls = []

    def bad(e):
        calls.append(e)
        raise ValueError("oops")
    eng.subscribe(bad)
    step(0.04)
    errs = [e for e in ev.of(ErrorEvent) if e.where == "subscriber"]
    assert errs and "oops" in errs[0].message and eng._thread.is_alive()


def test_a_render_in_flight_when_the_preview_freezes_is_never_shown(rig):
    slow, gate, started = gated_renderer()
    eng, sim, ev, step = rig(renderer=slow)
    eng.clock.t += 0.02
    assert started.wait(2)                        # a render of the live pose is running ...
    sim.set_visible(CFG.markers.carm, False)      # ... when the C-arm marker is lost
    for _ in range(5):
        eng.clock.t += 0.02
        time.sleep(0.01)
    deadline = time.monotonic() + 3
    while ev.status() != "frozen" and time.monotonic() < deadline:
        time.sleep(0.01)
    assert ev.status() == "frozen"
    gate.set()
    assert eng.wait_until_idle(3)
    assert ev.of(PreviewFrameEvent) == [] and eng.dropped_frozen == 1
