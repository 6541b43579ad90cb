"""The procedure: workflow + session journal + X-ray input, driven by operator actions.

One worker thread ("procedure") owns the :class:`~engine.session.Session` (which is not
thread-safe): every action the console or the autopilot sends is queued with :meth:`do`
and executed there, in order; X-ray images from sources that deliver on their own (DICOM
folder, frame grabber, IGTL) are polled there too. Results are published as immutable
events (``engine.procedure_events``) to subscribers (called on the worker thread, or on
the engine thread for the live overlays and side check of :mod:`engine.procedure_live`;
the Qt bridge re-posts them). Every decision the console shows is made here: what is
allowed, which shots are in view, the side check, the questions to answer before a
capture (:class:`ConfirmRequest`: never a modal dialog), each shot's checks, the view
guidance and "Return to" (``engine.procedure_guidance``), the live safe-diameter assessment in
the drill step and the predicted / achieved trajectories journaled at Start drilling /
Drilling done (``engine.procedure_assessment``), the plans (``plans``, their owner: each change
journaled and handed to guidance and the side check; loading, picking and the automatic plan
run on ``engine.procedure_planning``'s worker), "Register from X-rays" on a worker of its own
with the surgeon's accept or reject (``engine.procedure_xray_registration``).
An exposure is never refused: a capture always ends as a recorded shot (or, when the disk
fails, as an error that stops capture with nothing already written lost).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from types import MappingProxyType
from typing import Callable, Optional

import numpy as np

from engine.procedure_assessment import LiveAssessment, tracked_axis
from engine.config import Config
from engine.drr.display import DisplaySettings, to_display
from engine.events import ErrorEvent, ro
from engine.geometry import RigidTransform
from engine.guidance import view_centres
from engine.procedure_guidance import GuidanceLive
from engine.presentation import present, reanchored
from engine.procedure_prompt import focus, prompt
from engine.procedure_events import (ConfirmRequest, MessageEvent, ProcedureState, RegistrationEvent,
                                     ShotEvent, ShotsReleasedEvent)
from engine.procedure_live import LiveView, midline_x
from engine.plan_state import CurrentPlans, PlanInfo
from engine.procedure_planning import ACTIONS as PLAN_ACTIONS, PlanningService
from engine.procedure_xray_registration import ACTIONS as XRAY_ACTIONS, ENDED as XRAY_ENDED, XrayRegistrationLive
from engine.registration_state import CurrentRegistration, RegistrationInfo
from engine.workflow_model import WorkflowError
from engine.xray import shot_poses
from engine.xray.positioner_check import PositionerCheck
from engine import thread_priority
from engine.work_queue import WorkQueue
from engine.subscribers import Subscribers

log = logging.getLogger(__name__)
HEARTBEAT_S = 1.0

__all__ = ["ConfirmRequest", "MessageEvent", "Procedure", "ProcedureState", "ShotEvent"]


class Procedure:
    """Construct, ``subscribe``, ``attach(engine)``, ``start()``; ``do(action, arg)`` from any
    thread; ``stop()``.

    ``states``: the engine's marker watchdog (read only: pose history for the shot-pose
    rule); ``registration``: the registration's owner (``T_pre_source`` of shots);
    ``midline``: the patient's midline (CT LPS x, mm) for the side check; ``ct`` the
    session's ``LoadedCT`` (its plans and volume: guidance to the standard views and the
    live assessment; None: neither) and ``ct_hash`` its ``content_hash()`` if known;
    ``target_renderer(T_pre_source) -> uint8`` the target view's DRR (None: none);
    ``plans`` the plans' owner (default: the CT's, or the resumed session's last).
    """

    def __init__(self, cfg: Config, session, xray_source, states, *,
                 registration: Optional[CurrentRegistration] = None, midline: float = 0.0,
                 clock: Callable[[], float] = time.monotonic, poll_s: float = 0.05, ct=None,
                 ct_hash: Optional[str] = None, target_renderer: Optional[Callable] = None,
                 plans: Optional[CurrentPlans] = None):
        self.cfg = cfg
        self.session = session
        self.xray = xray_source
        self.states = states
        self.registration = registration or CurrentRegistration.from_config(cfg, clock)
        self.clock = clock
        self.poll_s = poll_s
        self._display = DisplaySettings(bone_dark=cfg.drr.bone_dark)
        self._subs: Subscribers = Subscribers()
        self._work = WorkQueue()
        self._thread: Optional[threading.Thread] = None
        self._stop = threading.Event()
        self._state: Optional[ProcedureState] = None
        self._confirm: Optional[ConfirmRequest] = None
        self._confirm_ids = 0
        self._positioner = PositionerCheck(cfg.xray.dicom.positioner_tolerance_deg)
        self.live = LiveView(cfg, midline, self._publish, clock)
        self.assessment = None if ct is None else LiveAssessment(cfg, ct.volume, self._publish, ct_hash=ct_hash,
                                                                  clock=clock)
        if self.assessment is not None:
            self.live.verdict_source = self.assessment.latest
        self.ct = ct
        self.plans = plans or CurrentPlans.from_loaded(ct, session, clock)
        self.guidance = GuidanceLive(cfg, self._publish, self.registration, self.plans.as_dicts(),
                                     self._view_centres(), target_renderer, clock)
        if self.assessment is not None:
            self.assessment.plan_source = self.plans.get
        self.planning = PlanningService(ct, self.plans, self._publish, self.assessment.assessor if self.assessment
                                        else (lambda timeout: None), clock)
        self._unsub_plans = self.plans.subscribe(lambda info: self.do("_plan", info))
        self.shots: dict[str, ShotEvent] = {}
        self.xray_registration = XrayRegistrationLive(cfg, ct, self.registration, session, self._publish,
                                                      lambda n: self.do(XRAY_ENDED, n), self.plans.as_dicts, clock)
        self._unsub_reg = self.registration.subscribe(lambda info: self.do("_registration", info))

    # -- plumbing -----------------------------------------------------------------------
    def subscribe(self, cb: Callable) -> Callable[[], None]:
        return self._subs.add(cb)

    def attach(self, engine) -> Callable[[], None]:
        """Hear the engine's tracking and tool events (the live overlays and side check, the
        guidance, the live assessment)."""
        parts = [self.live, self.guidance] + ([self.assessment] if self.assessment else [])
        unsubs = [engine.subscribe(x.on_event) for x in parts]

        def detach() -> None:
            for u in unsubs:
                u()
        return detach

    def _publish(self, ev) -> None:
        for cb in self._subs.snapshot():
            try:
                cb(ev)
            except Exception as exc:  # a subscriber's bug must not stop the procedure
                log.exception("procedure subscriber failed")
                if not isinstance(ev, ErrorEvent):
                    self._publish(ErrorEvent(self.clock(), "subscriber", str(exc), type(exc).__name__))

    def start(self) -> None:
        if self._thread is not None:
            return
        self.xray.start()
        if self.assessment is not None:
            self.assessment.start()          # builds (or loads) the distance map on its own thread
        self.guidance.start()
        self.planning.start()
        self._republish_recorded()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="procedure", daemon=True)
        self._thread.start()
        self.do("_registration", self.registration.get())
        for problem in self.plans.problems:
            self._publish(MessageEvent(self.clock(), "warn", problem))
        self.do("_state")

    def stop(self, timeout: float = 2.0) -> bool:
        if self._thread is None:
            return True
        self._stop.set()
        self._work.end()
        self._thread.join(timeout)
        ok = not self._thread.is_alive()
        self._thread = None
        self.xray.stop()
        ok = self.guidance.stop() and ok
        ok = all([self.xray_registration.stop(), self.planning.stop()]) and ok     # both stopped, always
        if self.assessment is not None:
            ok = self.assessment.stop() and ok
        return ok

    def do(self, action: str, arg=None) -> None:
        """Queue an operator action (``capture``, ``accept``, ... as in Session.do;
        ``confirm`` with ``{"id", "answer"}``; ``return_to`` with a view ("ap", "inlet",
        "teardrop": guide back to the side's accepted shot of it) or None (end the return);
        ``carm_reference`` with the C-arm's joint readings now ({"orbital": deg, ...}: its
        base frame for guidance); ``plan_load`` {"side", "path"}, ``plan_pick`` {"side",
        "point", "slice", "u", "v", "slices_id"}, ``plan_auto`` side, ``plan_set`` {"side",
        "entry", "target"}, ``plan_slices`` {"side"[, "watch"]} (``engine.procedure_planning``);
        ``export_plans`` a folder (None: the session's). Any thread."""
        self._work.put((action, arg))

    def wait_until_idle(self, timeout: float = 10.0) -> bool:
        return self._work.wait_until_idle(timeout)

    def backlog(self) -> int:
        """Actions and exposures queued and not yet handled."""
        return self._work.unfinished

    def state(self) -> Optional[ProcedureState]:
        return self._state

    # -- the worker ---------------------------------------------------------------------
    def _run(self) -> None:
        thread_priority.background()          # yield the cores to the GUI and tracking threads
        while not self._stop.is_set():
            try:
                item = self._work.get(self.poll_s)
            except queue.Empty:
                item = False
            if item is None:
                break
            try:
                if item:
                    self._execute(*item)
                self._collect_images()
                if self._state is not None and self.clock() - self._state.t >= HEARTBEAT_S:
                    self._publish_state()          # the phase timers on screen move on
            except Exception as exc:  # never a silently dead thread
                log.exception("procedure step failed")
                self._publish(ErrorEvent(self.clock(), "procedure", str(exc), type(exc).__name__))
            finally:
                if item:
                    self._work.done()

    def _execute(self, action: str, arg) -> None:
        if action == "_state":
            self._publish_state()
        elif action == "_registration":
            self._on_registration(arg)
        elif action == "capture":
            self._capture(dict(arg or {}))
        elif action == "confirm":
            self._answer(arg or {})
        elif action == "export_report":
            self._export(arg)
        elif action == "return_to":
            self._return_to(arg)
        elif action == "carm_reference":
            self._carm_reference(arg)
        elif action == "_calibration":
            self._use_calibration(arg)
        elif action in XRAY_ACTIONS:                  # its own worker; it says what it did
            self.xray_registration.do_now(action, arg, self.session.workflow, self.shots)
            self._publish_state()
        elif action == "_plan":
            self._on_plan(arg)
        elif action in PLAN_ACTIONS:
            self.planning.do(action, arg)          # its own worker: an exposure never waits for a plan
        elif action == "export_plans":
            self._export_plans(arg)
        else:
            try:
                side = self.session.workflow.active
                self.session.do(action, arg)
                if action == "start_drilling":
                    self._store_overlays()
                    self._journal_trajectory("predicted", side)
                elif action == "drilling_done":
                    self._journal_trajectory("achieved", side)
            except WorkflowError as exc:
                self._publish(MessageEvent(self.clock(), "warn", exc.reason))
            self._publish_state()

    def _return_to(self, view) -> None:
        wf = self.session.workflow
        s = wf.side()
        why = self.guidance.return_to(wf.active, s.step if s else None, view, dict(s.accepted) if s else {},
                                      self.shots)
        if why:
            self._publish(MessageEvent(self.clock(), "warn", why))
        self._publish_state()

    def _carm_reference(self, joints) -> None:
        level, text = self.guidance.take_reference(joints, self.states, self.clock())
        self._publish(MessageEvent(self.clock(), level, text))

    def _journal_trajectory(self, kind: str, side: Optional[str]) -> None:
        """Assess the tracked cannula's axis now and journal it (``predicted`` at Start
        drilling, ``achieved`` at Drilling done: the report's safe diameter)."""
        if self.assessment is None or side is None:
            return
        tip, axis, why = tracked_axis(self.states, self.cfg.markers, self.registration.T_P_Pre, self.live.tool,
                                      self.clock())
        problem = self.assessment.journal(self.session, side, kind, tip, axis, self.clock(), why)
        if problem:
            self._publish(MessageEvent(self.clock(), *problem))

    def _export(self, folder) -> None:
        from engine.report import build_report, write_exports

        report = build_report(self.session, self.cfg.report.include_patient_identity)
        try:
            paths = write_exports(report, self.session, folder)
        except OSError as exc:
            self._publish(MessageEvent(self.clock(), "error", f"report not written: {exc}"))
            return
        self._publish(MessageEvent(self.clock(), "info", "report written: " + ", ".join(str(p) for p in paths.values())))

    def _on_registration(self, info: RegistrationInfo) -> None:
        """Publish the registration; a change made while running goes into the journal."""
        T = info.T_P_Pre.matrix if info.T_P_Pre is not None else None
        if info.version > 0:
            self.session.note_registration(T, info.method, json_safe(dict(info.details)))
            self.shots.update(moved := reanchored(self.shots, info.T_P_Pre if info.known else None,
                                                  self.cfg.display, self.cfg.carm.sdd_mm))
            for ev in moved.values():              # the shots' poses in the CT, labels, frusta follow
                self._publish(ev)
            self.guidance.registration_changed()
        inv = info.T_P_Pre.inverse().matrix if info.T_P_Pre is not None else None
        self._publish(RegistrationEvent(self.clock(), info.known, ro(T), info.method, info.details, ro(inv)))
        if not info.known and info.details.get("error"):
            self._publish(MessageEvent(self.clock(), "error", f"not registered: {info.details['error']}"))

    def _view_centres(self) -> dict:
        ct = self.ct
        return {} if ct is None else view_centres(self.plans.as_dicts(), ct.volume.center_lps(),
                                                  self.cfg.ct.path == "phantom")

    def _on_plan(self, info: PlanInfo) -> None:
        """A plan set while running: journaled; guidance and the side check use it from now on."""
        from engine.session import SessionWriteError

        try:
            self.session.note_plan(info.record())
        except SessionWriteError as exc:
            self._publish(MessageEvent(self.clock(), "error", f"the {info.side} plan was not journaled: {exc}"))
        if self.ct is not None:
            self.live.midline = midline_x(self.ct, self.plans.as_dicts())
        self.guidance.set_plans(self.plans.as_dicts(), self._view_centres())
        self._publish_state()

    def _export_plans(self, folder) -> None:
        """The plans and the achieved trajectories as Slicer line markups (``engine.plan_export``)."""
        from engine.plan_export import export_session

        for ev in export_session(folder or self.session.folder, self.plans.snapshot(), self.session,
                                 self.cfg.assessment.planned_screw_length_mm, self.clock()):
            self._publish(ev)

    def _use_calibration(self, arg: dict) -> None:
        """A calibration now in use (``Stack.apply_calibration``): shot poses and overlays use
        ``arg["cfg"]`` from the next exposure on, and the session journals it."""
        from engine.kinematics import Tool

        cfg = arg["cfg"]
        self.cfg = self.live.cfg = cfg
        self.live.tool = Tool(cfg.tool.tip_mm, cfg.tool.n_tool)
        self.session.note_calibration(arg["kind"], arg["path"], arg["sha256"], arg["values"], arg["record"])
        self._publish(MessageEvent(self.clock(), "info", f"{arg['kind']} calibration in use "
                                                         f"({arg['record'].get('method', '')})"))

    # -- capture and its questions -------------------------------------------------------
    def _capture(self, meta: dict) -> None:
        if not getattr(self.xray, "can_shoot", False):
            self._publish(MessageEvent(self.clock(), "warn",
                                       f"exposures come from the C-arm ({self.xray.name}); take the X-ray there"))
            return
        question = self._question_before_capture(meta)
        if question is not None:
            self._confirm = question
            self._publish_state()
            return
        self.xray.shoot(**{k: v for k, v in meta.items() if k != "confirmed"})
        self._collect_images()

    def _question_before_capture(self, meta: dict) -> Optional[ConfirmRequest]:
        """What must be answered before this exposure: the side (none selected yet) or a
        cannula on the other side than the selected one. None: shoot."""
        confirmed = set(meta.get("confirmed", ()))
        if meta.get("purpose") == "calibration":
            return None                          # a calibration shot belongs to no side
        wf = self.session.workflow
        if wf.active is None and "side" not in confirmed:
            return self._ask("choose_side", "No side is selected. Which side is this X-ray for?",
                             (("left", "LEFT side"), ("right", "RIGHT side"), ("none", "No side")))
        warning = self.live.side_warning()
        if warning and "side_mismatch" not in confirmed:
            return self._ask("side_mismatch", f"{warning} Take the X-ray anyway?",
                             (("capture", "Take the X-ray"), ("cancel", "Cancel")))
        return None

    def _ask(self, kind: str, text: str, options: tuple) -> ConfirmRequest:
        self._confirm_ids += 1
        return ConfirmRequest(self._confirm_ids, kind, text, options)

    def _answer(self, arg: dict) -> None:
        q = self._confirm
        if q is None or arg.get("id") != q.id or arg.get("answer") not in {a for a, _ in q.options}:
            self._publish(MessageEvent(self.clock(), "warn", "that question is no longer open"))
            self._publish_state()
            return
        self._confirm = None
        answer = arg["answer"]
        confirmed = set(arg.get("confirmed", ()))
        if q.kind == "choose_side":
            confirmed.add("side")
            if answer in ("left", "right"):
                self.session.do("select_side", answer)
        elif answer == "cancel":
            self._publish(MessageEvent(self.clock(), "info", "X-ray not taken"))
            self._publish_state()
            return
        else:
            confirmed.add("side_mismatch")
        self._capture({"confirmed": tuple(confirmed)})
        self._publish_state()

    # -- recording ------------------------------------------------------------------------
    def _collect_images(self) -> None:
        for img in self.xray.poll():
            self._record(img)

    def _record(self, img) -> None:
        from engine.session import SessionWriteError

        m = self.cfg.markers
        poses = shot_poses(self.states, img.t_exposure, self.cfg, extra_markers=(m.tool, m.calibration))
        warnings = list(img.warnings)
        if img.meta.get("patient"):
            w = self.session.check_patient(img.meta["patient"])
            if w:
                warnings.append(w)
        if "positioner_deg" in img.meta and poses.T_P_source is not None:
            w = self._positioner.check(img.meta["positioner_deg"], poses.T_P_source)
            if w:
                warnings.append(w)
        tracker = {m: (p.T.matrix if p.T is not None else None) for m, p in poses.tracker_poses.items()}
        try:
            rec = self.session.record_shot(
                img.image, img.K, poses.T_P_source, tracker,
                flags={"moved": poses.moved, "stale": poses.stale},
                timestamps={"exposure": img.t_exposure, "utc": time.time()},
                exposure_s=img.exposure_s, purpose=img.meta.get("purpose"),
                source_meta=json_safe({**{k: v for k, v in img.meta.items() if k != "patient"},
                                       "warnings": warnings}))
        except SessionWriteError as exc:
            self._publish(MessageEvent(self.clock(), "error", f"capture stopped: {exc}"))
            self._publish_state()
            return
        ev = self._shot_event(rec.shot_id, rec.tag, img.image, img.K, poses.T_P_source, poses.overlay_ok,
                              poses.reasons, img.t_exposure, img.meta.get("fov_circle_px"), tuple(warnings),
                              tracker)
        self._publish(ev)
        if poses.reasons and img.meta.get("purpose") != "calibration":     # it carries no overlay
            self._publish(MessageEvent(self.clock(), "warn", "shot flagged, no overlay: " + "; ".join(poses.reasons)))
        for w in warnings:
            self._publish(MessageEvent(self.clock(), "warn", f"shot {rec.shot_id}: {w}"))
        self._publish_state()

    def _shot_event(self, shot_id, tag, image, K, T_P_source, overlay_ok, reasons, t_exposure, circle,
                    warnings=(), tracker=None) -> ShotEvent:
        """The event for a shot (kept in ``self.shots``); display black outside the FOV circle."""
        from engine.xray.source import fov_mask

        display = to_display(image, self._display)
        if circle is not None:
            display[~fov_mask(display.shape, circle)] = 0
        T_pre = None
        reg = self.registration.T_P_Pre
        if T_P_source is not None and reg is not None:
            T_pre = reg.inverse() @ T_P_source
        p = present(display, T_pre, K, self.cfg.display, self.cfg.carm.sdd_mm)
        ev = ShotEvent(shot_id, tag.side, tag.view, tag.purpose, ro(image, np.float32), ro(display, np.uint8),
                       ro(K), ro(T_P_source.matrix) if T_P_source is not None else None,
                       ro(T_pre.matrix) if T_pre is not None else None, overlay_ok, tuple(reasons), t_exposure,
                       p.shown, p.labels, p.frustum, tuple(warnings),
                       MappingProxyType({k: ro(v) for k, v in (tracker or {}).items() if v is not None}),
                       tuple(circle) if circle is not None else None)
        self.shots[shot_id] = ev
        return ev

    def _republish_recorded(self) -> None:
        """A resumed session: publish its shots from disk so the panels show them again."""
        from engine.session_store import SessionError, list_shot_ids, load_image, read_meta
        from engine.workflow_model import ShotTag
        from engine.xray.source import default_fov_circle

        shots_dir = self.session.shots_dir
        in_use = set(self.session.workflow.shots_in_use())
        for sid in (s for s in list_shot_ids(shots_dir) if s in in_use):
            try:
                meta = read_meta(shots_dir, sid)
                image = load_image(shots_dir, sid)
            except (SessionError, OSError, KeyError, ValueError) as exc:
                self._publish(MessageEvent(self.clock(), "warn", f"shot {sid} not shown: {exc}"))
                continue
            T = meta.get("T_P_source")
            T_P_source = RigidTransform(np.asarray(T, float)) if T is not None else None
            flags = meta.get("flags") or {}
            reasons = tuple(k for k in ("moved", "stale") if flags.get(k))
            source = meta.get("source") or {}
            circle = source.get("fov_circle_px")
            if circle is None and self.cfg.xray.source == "sim":
                circle = default_fov_circle(self.cfg.carm, image.shape)
            ev = self._shot_event(sid, ShotTag.from_dict(meta.get("tag") or {}), image,
                                  np.asarray(meta["K"], float), T_P_source,
                                  T_P_source is not None and not reasons, reasons,
                                  float((meta.get("timestamps") or {}).get("exposure", 0.0)), circle,
                                  tuple(source.get("warnings") or ()), meta.get("tracker_poses"))
            self._publish(ev)

    def _store_overlays(self) -> None:
        """At drilling start, keep the aligned trajectory on each accepted shot (report thumbnails)."""
        side = self.session.workflow.side()
        for view, sid in (side.accepted.items() if side else ()):
            ev = self.shots.get(sid)
            if ev is None:
                continue
            ov, _ = self.live.overlay_now(ev, display=False)
            if ov is not None and ov.visible:
                self.session.set_overlay(sid, ov.axis)

    # -- state ----------------------------------------------------------------------------
    def _in_view(self, side: Optional[str], pending: Optional[str]) -> dict[str, ShotEvent]:
        """The shots the console shows: the side's accepted views, and the pending shot
        (or, once the side is done, its last shot)."""
        wf = self.session.workflow
        ids = list(wf.sides[side].accepted.values()) if side else []
        if pending:
            ids.append(pending)
        elif side and wf.sides[side].step == "done":
            last = [sid for sid, e in self.shots.items() if e.side == side]
            ids += last[-1:]
        return {sid: self.shots[sid] for sid in ids if sid in self.shots}

    def _publish_state(self) -> None:
        wf = self.session.workflow
        in_use = set(wf.shots_in_use())
        released = tuple(sid for sid in self.shots if sid not in in_use)
        for sid in released:                           # on disk; nothing shows their pixels again
            del self.shots[sid]
        if released:
            self._publish(ShotsReleasedEvent(self.clock(), released))
        side = wf.side()
        allowed = {k: (a.ok, a.reason) for k, a in self.session.allowed_actions().items()}
        if not getattr(self.xray, "can_shoot", False):
            allowed["capture"] = (False, f"exposures come from the C-arm ({self.xray.name})")
        pending = side.pending if side else None
        step = side.step if side else None
        accepted = dict(side.accepted) if side else {}
        if self.assessment is not None:
            self.assessment.set_active(wf.active if step == "drill" else None)
        self.guidance.update(wf.active, step, accepted, self.shots)
        allowed.update(self.guidance.allowed(wf.active, accepted, self.shots))
        allowed.update(self.xray_registration.allowed_now(wf, self.shots))
        summaries = {s: MappingProxyType(wf.summary(s)) for s in wf.sides if wf.sides[s].step == "done"}
        can_shoot = getattr(self.xray, "can_shoot", False)
        safe = {s: MappingProxyType({"predicted": self.session.predicted_assessments.get(s),
                                     "achieved": self.session.assessments.get(s)}) for s in wf.sides}
        st = ProcedureState(
            t=self.clock(), side=wf.active, step=side.step if side else None,
            view_state=wf.view_state(), allowed=MappingProxyType(allowed),
            step_counts=MappingProxyType(dict(wf.step_counts()) if wf.active else {}),
            accepted=MappingProxyType({s: MappingProxyType(dict(wf.sides[s].accepted)) for s in wf.sides}),
            pending=pending, drilling=bool(side and side.drill == "drilling"),
            capture_stopped=self.session.capture_stopped, confirm=self._confirm,
            summaries=MappingProxyType(summaries), safe_diameters=MappingProxyType(safe),
            returning_to=self.guidance.returning_to,
            prompt=self.xray_registration.prompt(wf.active, step, "pending" if pending else wf.view_state(), allowed)
            or prompt(wf.active, side.step if side else None, "pending" if pending else wf.view_state(),
                      bool(side and side.drill == "drilling"), side.carm_view if side else None, can_shoot,
                      both_done={"left", "right"} <= set(summaries)),
            focus=focus(side.step if side else None),
            side_summary=MappingProxyType(wf.summary(wf.active)) if wf.active else None)
        self._state = st
        self.live.set_view(wf.active, self._in_view(wf.active, pending))
        self._publish(st)


def json_safe(obj):
    """A JSON-able copy of source metadata (numpy values to lists/floats; others to str)."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return str(obj)
