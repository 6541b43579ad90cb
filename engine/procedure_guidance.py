"""The procedure's view guidance: what it targets, the move left on every tracking batch, the target view's DRR.

The procedure thread says where the workflow stands (:meth:`GuidanceLive.update`): while a
side hunts an imaging view (the step's AP, inlet or teardrop) guidance targets that standard
view; after :meth:`return_to` ("Return to AP") it targets the stored pose of the side's
accepted shot of that view until the step or side changes or the return is ended (``None``),
and a :class:`StoredViewEvent` hands the console that X-ray to show beside the live preview.
On the engine thread every :class:`TrackingEvent` gives a :class:`GuidanceEvent`
(``engine.guidance``: the joints of the tracked C-arm, of the target, the move left, reached
or not); a target change publishes one at once from the last poses. A non-"ok" status is
published once per streak. The target's joints are recomputed only when the patient marker
moved (> 1 mm / 0.5°), so tracker noise on it does not make the target jitter.

Once per standard target, the target view's DRR is rendered on a latest-wins worker of its
own ("target-view-render", through the injected ``render(T_pre_source) -> uint8``, which
takes the projector's lock) and published as a :class:`TargetViewEvent`. ``publish`` may
be called on any of these threads (the Qt bridge posts).
"""

from __future__ import annotations

import threading
import time
from typing import Callable, Mapping, Optional

import numpy as np

from engine.events import TrackingEvent, ro
from engine.geometry import RigidTransform, pose_distance
from engine.guidance import Guide, ViewTarget, base_from_reference, off, standard_target, stored_target
from engine.preview_worker import LatestWinsWorker, RenderRequest
from engine.procedure_events import StoredViewEvent, TargetViewEvent
from engine.tracking.carm_kinematics import CArmJoints, CArmKinematics, CArmLimitError
from engine.workflow_model import VIEW_NAMES, VIEWS

PATIENT_MOVED_MM, PATIENT_MOVED_DEG = 1.0, 0.5


class GuidanceLive:
    """``cfg`` (carm, guidance, tracking, display, drr), ``registration`` (its owner),
    ``plans`` side -> {entry, target} (CT mm), ``centres`` view -> CT point
    (``engine.guidance.view_centres``), ``render`` the target view's renderer (None: no
    target DRR). ``start()`` / ``stop()`` the render worker."""

    def __init__(self, cfg, publish: Callable, registration, plans: Optional[Mapping], centres: Mapping,
                 render: Optional[Callable] = None, clock: Callable[[], float] = time.monotonic):
        self.cfg, self._publish, self.registration, self.clock = cfg, publish, registration, clock
        self.plans, self.centres = dict(plans or {}), dict(centres)
        self.kin = CArmKinematics(source_to_isocenter_mm=cfg.carm.source_to_isocenter_mm)
        base = cfg.guidance.T_S_Base
        if base is None and cfg.tracking.source == "sim":
            base = RigidTransform.identity()      # the simulated OR's room is the tracker frame
        self.guide = Guide.from_config(cfg, base) if base is not None else None
        self._lock = threading.RLock()
        self._side: Optional[str] = None
        self._target: Optional[ViewTarget] = None
        self._why_none = "no view to find now"
        self._returning: Optional[tuple] = None        # (side, step, view) of a "Return to"
        self._poses: tuple = (None, None)              # (T_S_C, T_S_P) last tracked, ok only
        self._target_j: Optional[CArmJoints] = None
        self._target_for: Optional[RigidTransform] = None
        self._T_target: Optional[np.ndarray] = None
        self._streak: Optional[tuple] = None
        self._render_wanted = False
        self._render_ids = 0
        self._render_key: Optional[tuple] = None
        self._render = render
        self._worker = LatestWinsWorker(lambda T, _: render(T), self._on_render, "target-view-render") \
            if render is not None and cfg.guidance.target_view_drr else None
        self.K_target = cfg.carm.K(cfg.drr.preview_px)

    def start(self) -> None:
        if self._worker:
            self._worker.start()

    def stop(self, timeout: float = 2.0) -> bool:
        return self._worker.stop(timeout) if self._worker else True

    # -- the procedure thread ---------------------------------------------------------------
    @property
    def returning_to(self) -> Optional[str]:
        with self._lock:
            return self._returning[2] if self._returning else None

    def why_not_return(self, side, view, accepted: Mapping, shots: Mapping) -> Optional[str]:
        """Why "Return to <view>" is refused now (None: allowed)."""
        if side is None:
            return "select a side first"
        if view not in VIEWS:
            return f"view must be one of {', '.join(VIEWS)}"
        sid = accepted.get(view)
        if sid is None:
            return f"no accepted {VIEW_NAMES[view]} shot on the {side} side to return to"
        ev = shots.get(sid)
        if ev is None or ev.T_P_source is None:
            return f"the accepted {VIEW_NAMES[view]} shot has no tracked pose"
        return None

    def allowed(self, side, accepted: Mapping, shots: Mapping) -> dict:
        """``return_to:<view>`` -> (ok, reason), and ``return_to`` (end the return)."""
        out = {}
        for v in VIEWS:
            why = self.why_not_return(side, v, accepted, shots)
            out[f"return_to:{v}"] = (why is None, why or "")
        out["return_to"] = (True, "") if self.returning_to else (False, "not returning to a view")
        return out

    def return_to(self, side, step, view: Optional[str], accepted: Mapping, shots: Mapping) -> Optional[str]:
        """Guide back to the accepted ``view`` of ``side`` (None: end the return). Returns
        the refusal reason, or None when done; ``update`` follows (the caller's state)."""
        if view is None:
            with self._lock:
                was, self._returning = self._returning, None
            if was:
                self._publish(StoredViewEvent(self.clock(), side, None, None, None))
            return None
        why = self.why_not_return(side, view, accepted, shots)
        if why:
            return why
        with self._lock:
            self._returning = (side, step, view)
        sid = accepted[view]
        self._publish(StoredViewEvent(self.clock(), side, view, sid, shots[sid]))
        return None

    def set_plans(self, plans: Optional[Mapping], centres: Mapping) -> None:
        """New plans (side -> {entry, target}, from the plans' owner) and view centres: the
        next :meth:`update` chooses its target afresh (a teardrop along the new plan)."""
        with self._lock:
            self.plans, self.centres = dict(plans or {}), dict(centres)
            self._target = None

    def update(self, side, step, accepted: Mapping, shots: Mapping) -> None:
        """The workflow now: choose the target (see the module doc) and publish at once."""
        ended = None
        with self._lock:
            r = self._returning
            if r and (r[0] != side or r[1] != step or accepted.get(r[2]) not in shots):
                ended, self._returning, r = r, None, None
            target, why = None, "no view to find now"
            if r:
                sid = accepted[r[2]]
                target = stored_target(r[2], sid, shots[sid].T_P_source)
            elif side and step in VIEWS:
                plan = self.plans.get(side)
                if step == "teardrop" and plan is None:
                    why = f"no plan for the {side} side: the teardrop view runs along it"
                elif step != "teardrop" and step not in self.centres:
                    why = "no CT: the standard views are found in it"
                else:
                    target = standard_target(step, plan, self.centres, self.cfg.guidance)
            key = (side, target.view, target.mode, target.shot_id) if target else None
            old = (self._side, self._target.view, self._target.mode, self._target.shot_id) if self._target else None
            if key != old:
                self._side, self._target, self._why_none = side, target, why
                self._target_j = self._target_for = self._T_target = None
                self._streak = None
                self._render_wanted = target is not None and target.mode == "standard"
                if target is None or target.mode != "standard":
                    self._clear_render(side)
        if ended:
            self._publish(StoredViewEvent(self.clock(), ended[0], None, None, None))
        if key != old:
            self._reading()

    def registration_changed(self) -> None:
        """A new registration (e.g. from X-rays): the target's joints, and its DRR, follow it."""
        with self._lock:
            self._target_j = self._target_for = self._T_target = None
            self._streak = None
            self._render_wanted = self._target is not None and self._target.mode == "standard"
        self._reading()

    def set_reference(self, joints: CArmJoints, T_S_C: RigidTransform) -> None:
        """A real C-arm's base from its tracked marker at ``joints`` read off its display."""
        base = base_from_reference(self.kin, T_S_C @ self.cfg.carm.T_C_Source, joints)
        with self._lock:
            self.guide = Guide.from_config(self.cfg, base)
            self._target_j = self._target_for = None
            self._streak = None
        self._reading()

    def take_reference(self, joints, states, t: float) -> tuple[str, str]:
        """``carm_reference``: the C-arm's base from its median tracked pose over the last
        200 ms (``states``: the engine's watchdog) and its ``joints`` now ({"orbital": deg,
        ...} as its display reads). Returns (level, message) for the operator."""
        try:
            j = CArmJoints(**{k: float(v) for k, v in dict(joints or {}).items()})
        except (TypeError, ValueError) as exc:
            return "warn", f"C-arm reference not taken: {exc}"
        pose = states.pose_at_exposure(self.cfg.markers.carm, t)
        if pose.T is None or pose.stale or pose.moved:
            return "warn", "C-arm reference not taken: the C-arm marker must be tracked and still"
        self.set_reference(j, pose.T)
        return "info", "C-arm base frame set from the reference pose"

    # -- the engine thread ------------------------------------------------------------------
    def on_event(self, ev) -> None:
        if not isinstance(ev, TrackingEvent):
            return
        c, p = ev.markers.get("carm"), ev.markers.get("patient")
        with self._lock:
            self._poses = (RigidTransform(c.T) if c is not None and c.T is not None else None,
                           RigidTransform(p.T) if p is not None and p.T is not None else None)
        self._reading()

    def _reading(self) -> None:
        # published under the lock: the procedure and engine threads both call this, and
        # the console must see the readings in order (subscribers only post or store)
        with self._lock:
            ev = self._compute()
            streak = (ev.status, ev.view, ev.mode)
            if ev.status != "ok" and streak == self._streak:
                return
            self._streak = streak
            self._publish(ev)
            if self._render_wanted and self._T_target is not None and self._worker is not None:
                self._render_wanted = False
                self._render_ids += 1
                self._render_key = (self._side, ev.view, self._render_ids)
                self._worker.submit(RenderRequest(self._render_ids, RigidTransform(self._T_target), True,
                                                  self.clock(), self.clock()))

    def _compute(self):
        """The GuidanceEvent now (lock held)."""
        t, side, target = self.clock(), self._side, self._target
        if target is None:
            return off(t, side, None, "off", self._why_none)
        if self.guide is None:
            return off(t, side, target, "no_base", "the C-arm's base frame is not known: set guidance.T_S_Base "
                                                    "or take a reference pose")
        T_S_C, T_S_P = self._poses
        if T_S_C is None or T_S_P is None:
            return off(t, side, target, "not_tracked", "C-arm or patient marker not tracked")
        reg = self.registration.T_P_Pre
        if target.mode == "standard" and reg is None:
            return off(t, side, target, "no_registration", "CT-to-patient registration not known")
        if self._target_j is None or max(np.divide(pose_distance(self._target_for, T_S_P),
                                                   (PATIENT_MOVED_MM, PATIENT_MOVED_DEG))) > 1.0:
            try:
                self._target_j = self.guide.target_joints(target, T_S_P, reg)
            except CArmLimitError as exc:
                return off(t, side, target, "unreachable", f"{VIEW_NAMES[target.view]} is out of the C-arm's "
                                                           f"reach: {exc}")
            self._target_for = T_S_P
            T = self.guide.source_pose(self._target_j)
            self._T_target = ro(((T_S_P @ reg).inverse() @ T).matrix) if reg is not None else None
        return self.guide.reading(t, side, target, self._target_j, T_S_C, self._T_target)

    # -- the target view's DRR (its worker) ---------------------------------------------------
    def _clear_render(self, side) -> None:
        if self._render_key is not None:
            self._render_key = None
            if self._worker:
                self._worker.cancel()
            self._publish(TargetViewEvent(self.clock(), side, None, None, None, reason="no target view now"))

    def _on_render(self, result) -> None:
        from engine.presentation import present

        with self._lock:
            key = self._render_key
        if key is None or key[2] != result.request.request_id:
            return                                   # the target changed meanwhile
        T = result.request.T_pre_source
        if result.error is not None:
            self._publish(TargetViewEvent(self.clock(), key[0], key[1], ro(T.matrix), None,
                                          reason=f"not rendered: {result.error}"))
            return
        img = np.array(result.image, copy=True)
        img.setflags(write=False)
        K = self.cfg.carm.K(img.shape[1])
        p = present(img, T, K, self.cfg.display, self.cfg.carm.sdd_mm)
        self._publish(TargetViewEvent(self.clock(), key[0], key[1], ro(T.matrix), img, p.shown, p.labels, ro(K)))
