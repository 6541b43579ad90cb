"""The engine thread: tracking input, watchdog, kinematic chain, latest-wins preview.

One thread ("engine") polls the tracking source, feeds the marker watchdog, computes the
chain (``T_pre_source``, the tool) and publishes immutable events (``engine.events``) to
subscribers. **Callbacks run on the engine thread**; the Qt bridge re-posts them and must
return quickly. Rendering is injected: ``render(T_pre_source, still) -> image`` runs on a
latest-wins worker (``preview_worker``), so a new tracking frame supersedes a render not
yet started and no queue of stale poses builds up. A preview is requested only while the
registration is known and the C-arm and patient markers are ``ok``; otherwise a "frozen"
(or "no_registration") status is published and nothing is rendered. While the C-arm moves,
coarse frames (``still=False``) are rendered whenever the image would move more than
``rerender_detector_mm`` on the detector; once C-arm and patient have rested ``still_s``
(tracker noise is not motion), one still, full-quality frame is rendered from the median
pose of that rest. A failing source or renderer becomes an ErrorEvent and an "error"
status; the thread keeps going. Construct, ``subscribe``, then ``start()``; ``stop()``
joins within 2 s. Public methods may be called from any thread.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Callable

import numpy as np

from engine import kinematics as kin
from engine.events import (ErrorEvent, Event, MarkerView, PreviewFrameEvent, PreviewRequestEvent,
                           PreviewStatusEvent, ToolPoseEvent, TrackingEvent, frozen_map, ro)
from engine.geometry import RigidTransform
from engine.preview_worker import LatestWinsWorker, RenderRequest, RenderResult
from engine.registration_state import CurrentRegistration
from engine.subscribers import Subscribers
from engine.tracking.source import TrackingSource
from engine.tracking.state import MarkerStates

log = logging.getLogger(__name__)
Renderer = Callable[[RigidTransform, bool], np.ndarray]
REST_CHECK_S = 0.05


def image_motion_mm(a: RigidTransform, b: RigidTransform, sdd_mm: float, iso_mm: float) -> float:
    """How far (detector mm) anatomy around the isocentre moves in the image between source
    poses a and b: points of the isocentre plane and 100 mm before and behind it (a C-arm
    turning about its isocentre barely moves the isocentre's own image)."""
    off = 75.0
    pts = np.array([[0, 0, iso_mm], [off, 0, iso_mm], [-off, 0, iso_mm], [0, off, iso_mm], [0, -off, iso_mm],
                    [0, 0, iso_mm - 100.0], [0, 0, iso_mm + 100.0]])
    world = a @ pts
    pb = b.inverse() @ world
    return float(np.max(np.linalg.norm(sdd_mm * (pb[:, :2] / pb[:, 2:] - pts[:, :2] / pts[:, 2:]), axis=1)))


class Engine:
    """Owns a tracking source, the watchdog (``self.states``) and the preview pipeline."""

    def __init__(self, source: TrackingSource, *, markers: dict[str, str], T_C_Source: RigidTransform,
                 tool: kin.Tool, T_P_Pre: RigidTransform | None = None,
                 registration: CurrentRegistration | None = None, renderer: Renderer | None = None,
                 stale_after_s: float = 0.5, still_s: float = 0.25, sdd_mm: float = 1020.0,
                 source_to_isocenter_mm: float = 600.0, rerender_detector_mm: float = 1.2,
                 clock: Callable[[], float] = time.monotonic, poll_s: float = 0.005,
                 presenter: Callable | None = None):
        self.source, self.clock, self.poll_s = source, clock, poll_s
        self.presenter = presenter          # (image, T_pre_source) -> engine.presentation.Presented
        self.roles = dict(markers)              # role -> device name
        self.T_C_Source, self.tool, self.still_s = T_C_Source, tool, still_s
        # the registration's one owner (``registration_state``); ``T_P_Pre`` starts a private one
        self.registration = registration or CurrentRegistration(T_P_Pre, "config", clock)
        self._unsub_reg = self.registration.subscribe(self._on_registration)
        self.sdd_mm, self.iso_mm, self.rerender_mm = sdd_mm, source_to_isocenter_mm, rerender_detector_mm
        self.states = MarkerStates(self.roles.values(), stale_after_s, clock=clock)
        self._subs: Subscribers[Event] = Subscribers()
        self._results: deque[RenderResult] = deque()
        self._worker = LatestWinsWorker(renderer, self._results.append) if renderer else None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cv = threading.Condition()
        self._loops = 0
        self._idle = False
        self._next_id = 0
        self._status: tuple[str, str] | None = None
        self._last_states: dict[str, str] = {}
        self._last_req: RigidTransform | None = None
        self._still_done = False
        self._errors: dict[str, str] = {}         # where -> message of the current failure streak
        self._source_retry_at = -np.inf
        self._render_retry_at = -np.inf
        self._rest_checked, self._at_rest = -np.inf, False
        self._reset = False
        self.dropped_frozen = 0

    @classmethod
    def from_config(cls, cfg, source: TrackingSource, renderer: Renderer | None = None,
                    clock: Callable[[], float] = time.monotonic, **overrides) -> "Engine":
        from engine.presentation import present

        m = cfg.markers

        def presenter(img, T):
            return present(img, T, cfg.carm.K(img.shape[1]), cfg.display, cfg.carm.sdd_mm)

        kw = dict(markers={"carm": m.carm, "patient": m.patient, "tool": m.tool}, presenter=presenter,
                  T_C_Source=cfg.carm.T_C_Source, tool=kin.Tool(cfg.tool.tip_mm, cfg.tool.n_tool),
                  registration=CurrentRegistration.from_config(cfg, clock), renderer=renderer, stale_after_s=cfg.tracking.stale_after_s,
                  still_s=cfg.drr.still_s, sdd_mm=cfg.carm.sdd_mm,
                  source_to_isocenter_mm=cfg.carm.source_to_isocenter_mm,
                  rerender_detector_mm=cfg.carm.detector_mm / cfg.drr.preview_px, clock=clock)
        return cls(source, **{**kw, **overrides})

    # -- control (any thread) -----------------------------------------------------------
    def subscribe(self, callback: Callable[[Event], None]) -> Callable[[], None]:
        """Call ``callback(event)`` on the engine thread for every event; returns an unsubscribe."""
        return self._subs.add(callback)

    def set_registration(self, T_P_Pre: RigidTransform | None, method: str = "manual") -> None:
        """Set (or clear, None) the CT-to-patient-marker registration (on its owner)."""
        self.registration.set(T_P_Pre, method)

    def set_calibration(self, T_C_Source: RigidTransform | None = None, tool: kin.Tool | None = None) -> None:
        """Use a new ``T_C_Source`` and/or cannula calibration from the next tracking step on
        (the preview starts afresh). Any thread."""
        if T_C_Source is not None:
            self.T_C_Source = T_C_Source
        if tool is not None:
            self.tool = tool
        self._reset = True

    def _on_registration(self, info) -> None:
        self._reset = True          # the engine thread starts the preview afresh

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self.source.start()
        if self._worker:
            self._worker.start()
        self._thread = threading.Thread(target=self._run, name="engine", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> bool:
        """Stop the thread, the render worker and the source; True if all ended within ``timeout``."""
        deadline = time.monotonic() + timeout
        self._stop.set()
        ok = True
        if self._thread is not None:
            self._thread.join(max(0.0, deadline - time.monotonic()))
            ok = not self._thread.is_alive()
            self._thread = None
        if self._worker:
            ok = self._worker.stop(max(0.0, deadline - time.monotonic())) and ok
        try:
            self.source.stop()
        except Exception:   # stopping must finish; the failure is logged
            log.exception("tracking source failed to stop")
        return ok

    def wait_until_idle(self, timeout: float = 2.0) -> bool:
        """Block until the engine has run two loops since the call, no render is pending or
        running and every result is published. For tests; False on timeout."""
        deadline = time.monotonic() + timeout
        with self._cv:
            target = self._loops + 2
            while not (self._loops >= target and self._idle):
                left = deadline - time.monotonic()
                if left <= 0 or self._thread is None:
                    return False
                self._cv.wait(min(left, 0.05))
            return True

    # -- engine thread ----------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._step()
            except Exception as exc:   # the loop must survive anything; say what happened
                log.exception("engine step failed")
                self._error("engine", exc)
            with self._cv:
                # idle: nothing waits to be rendered or published at the end of this loop
                self._idle = not self._results and (self._worker is None or self._worker.idle)
                self._loops += 1
                self._cv.notify_all()
            self._stop.wait(self.poll_s)

    def _step(self) -> None:
        now = self.clock()
        samples = self._poll(now)
        self.states.update(samples)
        snap = self.states.snapshot()
        st = {role: snap[dev] for role, dev in self.roles.items() if dev in snap}
        states = {r: s.state for r, s in st.items()}
        if samples or states != self._last_states:
            self._last_states = states
            views = {r: MarkerView(r, s.marker, s.state, ro(s.T.matrix) if s.T else None, s.age_s, s.reason)
                     for r, s in st.items()}
            self._publish(TrackingEvent(now, frozen_map(views), len(samples), self.source.clock_status()))
            self._publish(self._tool_event(now, st))
        self._preview(now, st, bool(samples))
        while self._results:
            self._on_result(self._results.popleft())

    def _poll(self, now: float):
        if now < self._source_retry_at:
            return []
        try:
            samples = self.source.poll()
        except Exception as exc:
            log.exception("tracking source failed")
            self._error("source", exc)
            self._source_retry_at = now + 0.5
            return []
        self._errors.pop("source", None)
        return samples

    def _live(self, st, role) -> RigidTransform | None:
        s = st.get(role)
        return s.T if s is not None and s.state == "ok" else None

    def _tool_event(self, now, st) -> ToolPoseEvent:
        T_S_T, T_S_P, T_S_C = self._live(st, "tool"), self._live(st, "patient"), self._live(st, "carm")
        reg = self.registration.T_P_Pre
        T_pre_T = tip = axis = T_T_src = None
        if T_S_T is not None and T_S_P is not None and reg is not None:
            T_pre_T = kin.tool_in_ct(reg, T_S_P, T_S_T)
            tip, axis = T_pre_T @ self.tool.tip_mm, T_pre_T.apply_vector(self.tool.n_tool)
        if T_S_T is not None and T_S_C is not None:
            T_T_src = kin.T_T_source_live(T_S_T, T_S_C, self.T_C_Source)
        m = lambda T: ro(T.matrix) if T is not None else None   # noqa: E731
        return ToolPoseEvent(now, T_S_T is not None, m(T_S_T), m(T_pre_T), ro(tip), ro(axis), m(T_T_src))

    def _preview(self, now, st, fresh: bool) -> None:
        if self._reset:
            self._reset, self._last_req, self._still_done, self._at_rest = False, None, False, False
            fresh = True
        reg, T_S_C, T_S_P = self.registration.T_P_Pre, self._live(st, "carm"), self._live(st, "patient")
        if "source" in self._errors:
            status = ("error", f"tracking source failed: {self._errors['source']}")
        elif reg is None:
            status = ("no_registration", "CT-to-patient registration not known")
        elif self._worker is None:
            status = ("no_renderer", "no DRR renderer")
        elif T_S_C is None or T_S_P is None:
            bad = [f"{r} marker {st[r].state}" if r in st else f"{r} marker lost"
                   for r in ("carm", "patient") if self._live(st, r) is None]
            status = ("frozen", ", ".join(bad))
        elif "renderer" in self._errors:
            status = ("error", f"renderer failed: {self._errors['renderer']}")
        else:
            status = ("live", "")
        self._set_status(now, *status)
        if status[0] != "live" and not status[1].startswith("renderer failed"):
            if self._worker:
                self._worker.cancel()
            self._last_req, self._still_done, self._at_rest = None, False, False
            return
        if not fresh or now < self._render_retry_at:
            return
        T = kin.T_pre_source(reg, T_S_P, T_S_C, self.T_C_Source)
        t_trk = max(st["carm"].t_sample, st["patient"].t_sample)
        moved = None if self._last_req is None else image_motion_mm(self._last_req, T, self.sdd_mm, self.iso_mm)
        # the rest test (medians of the window) runs at most every REST_CHECK_S, and not at
        # all while plainly moving (far beyond tracker noise); in between its verdict stands
        if moved is not None and moved > 4 * self.rerender_mm:
            self._at_rest, self._rest_checked = False, now
        elif now - self._rest_checked >= REST_CHECK_S:
            self._rest_checked = now
            rest = self._rest_pose(reg, st)
            self._at_rest = rest is not None
            if rest is not None and (not self._still_done or image_motion_mm(
                    self._last_req, rest, self.sdd_mm, self.iso_mm) > self.rerender_mm):
                # at rest: one still frame from the median pose; again only if it drifts
                self._still_done = True
                self._submit(now, rest, True, t_trk)
        if self._at_rest:
            return
        self._still_done = False
        if moved is None or moved > self.rerender_mm:
            self._submit(now, T, False, t_trk)

    def _rest_pose(self, reg, st) -> RigidTransform | None:
        """``T_pre_source`` from the median C-arm and patient poses of the last ``still_s``
        when both rested there (not moved > 0.5 mm / 0.2°, not stale), else None. Tracker
        noise alone never counts as motion, so a still frame comes even from a noisy tracker."""
        w = max(self.still_s, 0.05)
        c = self.states.pose_at_exposure(self.roles["carm"], st["carm"].t_sample, window_s=w)
        p = self.states.pose_at_exposure(self.roles["patient"], st["patient"].t_sample, window_s=w)
        if c.T is None or p.T is None or c.moved or p.moved or c.stale or p.stale:
            return None
        return kin.T_pre_source(reg, p.T, c.T, self.T_C_Source)

    def _submit(self, now, T, still, t_trk) -> None:
        self._next_id += 1
        self._last_req = T
        req = RenderRequest(self._next_id, T, still, now, t_trk)
        self._publish(PreviewRequestEvent(req.request_id, now, t_trk, ro(T.matrix), still))
        self._worker.submit(req)

    def _on_result(self, r: RenderResult) -> None:
        now = self.clock()
        if r.error is not None:
            self._error("renderer", r.error)
            # retry once a second from the then-current pose, not on every tracking frame
            self._last_req, self._still_done, self._render_retry_at = None, False, now + 1.0
            self._at_rest = False
            return
        self._errors.pop("renderer", None)
        q = r.request
        if self._status is None or self._status[0] != "live":
            self.dropped_frozen += 1         # rendered before the freeze: never shown as live
            return
        img = np.array(r.image, copy=True)
        img.setflags(write=False)
        p = self.presenter(img, q.T_pre_source) if self.presenter is not None else None
        self._publish(PreviewFrameEvent(q.request_id, q.t_request, now, q.t_tracking,
                                        ro(q.T_pre_source.matrix), q.still, img, r.render_s,
                                        p.shown if p else None, p.labels if p else None,
                                        p.frustum if p else None))

    def _set_status(self, now, status: str, reason: str) -> None:
        if self._status != (status, reason):
            self._status = (status, reason)
            self._publish(PreviewStatusEvent(now, status, reason))

    def _error(self, where: str, exc: BaseException) -> None:
        msg = f"{type(exc).__name__}: {exc}"
        if self._errors.get(where) == msg:
            return      # the same failure again: said once per streak
        self._errors[where] = msg
        self._publish(ErrorEvent(self.clock(), where, msg, type(exc).__name__))

    def _publish(self, ev: Event) -> None:
        subs = self._subs.snapshot()
        for cb in subs:
            try:
                cb(ev)
            except Exception as exc:   # one bad subscriber must not stop the others
                log.exception("event subscriber failed on %s", type(ev).__name__)
                if not isinstance(ev, ErrorEvent):
                    err = ErrorEvent(self.clock(), "subscriber", f"{type(exc).__name__}: {exc}", type(exc).__name__)
                    for other in subs:
                        if other is not cb:
                            try:
                                other(err)
                            except Exception:
                                log.exception("event subscriber failed on ErrorEvent")
