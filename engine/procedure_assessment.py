"""The procedure's safe-diameter assessment: the cannula's axis assessed live on a worker of its own, latest wins.

:class:`LiveAssessment` builds the session CT's :class:`~engine.assessment.Assessor` once, on
its worker thread ("assessment": the cached distance map is loaded, or built and cached,
seconds), never on the engine or GUI thread. While a side is in the drill step
(:meth:`set_active`, the procedure thread), every tool pose the engine publishes reaches
:meth:`on_event` (engine thread), which only keeps the pose and wakes the worker; the worker
finds where the cannula's axis meets the bone surface (ahead of a tip outside bone, behind a
tip already drilling), assesses the screws from there and publishes an
:class:`~engine.procedure_events.AssessmentEvent` with the verdict (:func:`verdict`). A pose
still waiting when a newer one arrives is dropped, so the engine thread never waits and the
rate is the tracker's while a query (~0.1-0.3 ms) is faster than it. :meth:`assess` runs
one assessment on the caller's thread (the procedure's, at Start drilling and Drilling
done). ``publish`` is called on the worker thread (or the caller's, for :meth:`assess`).
"""

from __future__ import annotations

import logging
import threading
import time
from types import MappingProxyType
from typing import Callable, Optional

import numpy as np

from engine.assessment import AssessmentError, Assessor, TrajectoryAssessment
from engine.events import ToolPoseEvent, ro
from engine.kinematics import tool_in_ct
from engine.procedure_events import VERDICT_COLOURS, AssessmentEvent
from engine.session_store import SessionWriteError
from engine import thread_priority

log = logging.getLogger(__name__)


def verdict(a: TrajectoryAssessment, a_cfg) -> str:
    """The planned screw's verdict (``a_cfg``: ``AssessmentConfig``) on trajectory ``a``.

    For the screw of ``planned_screw_length_mm``: "breach" when a screw of the planned
    diameter along this axis would cross the *outer* bone surface (its radius exceeds the
    axis's clearance to the wall's inner face plus the cortex, so the axis leaving the bone
    is a breach too); "tight" when the maximum safe diameter (inside the cortical wall) is
    below the planned diameter + ``tight_margin_mm``; else "ok". (``LengthResult.breach``
    is stricter: the axis itself enters the wall.)
    """
    r = next(x for x in a.results if x.length_mm == float(a_cfg.planned_screw_length_mm))
    radius = a_cfg.planned_screw_diameter_mm / 2.0
    if r.beyond_ct or r.min_clearance_mm + a_cfg.cortex_mm < radius:
        return "breach"
    if r.max_safe_diameter_mm < a_cfg.planned_screw_diameter_mm + a_cfg.tight_margin_mm:
        return "tight"
    return "ok"


def tracked_axis(states, markers, T_P_Pre, tool, t: float, window_s: float = 0.2):
    """``(tip, axis, "")``: the cannula's tip and unit drilling axis in the CT (LPS mm) from
    the median tool and patient-marker poses of the ``window_s`` before ``t`` (as a shot's
    poses are taken; ``states`` the engine's ``MarkerStates``, ``markers`` the config's
    device names); ``(None, None, why)`` when they are not known."""
    if T_P_Pre is None:
        return None, None, "the CT-to-patient registration is not known"
    tp = states.pose_at_exposure(markers.tool, t, window_s=window_s)
    pp = states.pose_at_exposure(markers.patient, t, window_s=window_s)
    if tp.T is None or tp.stale or pp.T is None or pp.stale:
        return None, None, f"cannula or patient marker not tracked in the last {window_s * 1000:.0f} ms"
    T = tool_in_ct(T_P_Pre, pp.T, tp.T)
    return T @ tool.tip_mm, T.apply_vector(tool.n_tool), ""


def plan_deviation(plan, a: TrajectoryAssessment) -> dict:
    """How far the assessed axis ``a`` is from ``plan`` (a PlanInfo, or None): the angle
    between their directions (deg) and the distance between their entries (mm)."""
    if plan is None:
        return {}
    cos = float(np.clip(np.dot(a.direction, plan.direction), -1.0, 1.0))
    return {"plan_angle_deg": float(np.degrees(np.arccos(cos))),
            "plan_entry_mm": float(np.linalg.norm(np.subtract(a.entry, plan.entry)))}


class LiveAssessment:
    """Construct with the CT's ``volume`` (and ``ct_hash``, its ``content_hash()``, when the
    caller has it: hashing a large CT takes seconds), ``cfg`` (its ``assessment`` section,
    ``threads.numba``) and ``publish``; ``start()``, ``stop()``. ``assessor`` injects a
    built one (tests)."""

    def __init__(self, cfg, volume, publish: Callable, *, ct_hash: Optional[str] = None,
                 clock: Callable[[], float] = time.monotonic, assessor: Optional[Assessor] = None):
        self.cfg, self.a, self._volume, self._hash = cfg, cfg.assessment, volume, ct_hash
        self._publish, self.clock = publish, clock
        self._assessor = assessor
        self._error: Optional[str] = None
        self._ready = threading.Event()
        if assessor is not None:
            self._ready.set()
        self._cv = threading.Condition()
        self._pending: Optional[ToolPoseEvent] = None
        self._side: Optional[str] = None
        self._stop = False
        self._thread: Optional[threading.Thread] = None
        self._last: Optional[AssessmentEvent] = None
        self._last_status: Optional[str] = None
        # side -> its plan now (``CurrentPlans.get``): the cannula's deviation from it
        self.plan_source: Optional[Callable] = None
        self.assessed = 0               # live assessments published (bench)
        self.dropped = 0                # poses superseded before the worker took them

    # -- lifecycle ----------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is None:
            self._stop = False
            self._thread = threading.Thread(target=self._run, name="assessment", daemon=True)
            self._thread.start()

    def stop(self, timeout: float = 2.0) -> bool:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        if self._thread is None:
            return True
        # a distance map being built cannot be interrupted: the thread ends after it (daemon)
        self._thread.join(timeout)
        ok = not self._thread.is_alive()
        self._thread = None
        return ok

    def wait_ready(self, timeout: float) -> bool:
        """Whether the assessor is built (False on timeout or when building failed)."""
        return self._ready.wait(timeout) and self._assessor is not None

    def assessor(self, timeout: float = 0.0) -> Optional[Assessor]:
        """The built assessor, waiting up to ``timeout`` s for it (None: not built, or failed).
        Its queries may run on any thread (the planning worker's too)."""
        self._ready.wait(timeout)
        return self._assessor if self._ready.is_set() else None

    @property
    def error(self) -> Optional[str]:
        """Why no assessor could be built (one line), else None."""
        return self._error

    # -- the procedure thread -------------------------------------------------------------
    def set_active(self, side: Optional[str]) -> None:
        """Assess live for ``side`` (its drill step); None: stop (a last "off" event is
        published so the console clears the numbers)."""
        with self._cv:
            changed, self._side = side != self._side, side
            if side is None:
                self._pending = None
        if changed and side is None:
            self._last = None
            self._last_status = None
            self._publish(AssessmentEvent(self.clock(), None, "live", "off", "not in the drill step"))

    def latest(self) -> Optional[AssessmentEvent]:
        """The last live assessment (None when off): the overlay's colour."""
        return self._last

    def assess(self, side: Optional[str], kind: str, tip_pre, axis_pre, t_pose: float,
               wait_s: float = 30.0) -> AssessmentEvent:
        """One assessment of the axis from ``tip_pre`` along ``axis_pre`` (CT LPS), on the
        caller's thread; waits up to ``wait_s`` for the assessor. Published, and returned."""
        if not self._ready.wait(wait_s) or self._assessor is None:
            ev = AssessmentEvent(self.clock(), side, kind, "not_ready" if self._error is None else "error",
                                 self._error or "the distance map is not built yet")
        else:
            ev = self._event(side, kind, tip_pre, axis_pre, t_pose)
        self._publish(ev)
        return ev

    def journal(self, session, side: str, kind: str, tip_pre, axis_pre, t: float, why: str = ""):
        """Assess (:meth:`assess`) and journal it in ``session`` (``record_assessment``);
        returns None, or (level, message) for the operator when it could not be done
        (``why``: the reason the tip is None)."""
        ev = self.assess(side, kind, tip_pre, axis_pre, t) if tip_pre is not None else None
        if ev is None or ev.status != "ok":
            return "warn", f"the {kind} trajectory was not assessed: {why or ev.reason}"
        details = {"entry_mm": ev.entry_pre.tolist(), "direction": ev.direction_pre.tolist(),
                   "tip_mm": ev.tip_pre.tolist(), "verdict": ev.verdict,
                   "narrowest_at_mm": {k: float(v) for k, v in ev.narrowest_depth_mm.items()}}
        try:
            session.record_assessment(side, ev.diameters_mm, kind=kind, details=details)
        except SessionWriteError as exc:
            return "error", f"the {kind} trajectory was not journaled: {exc}"
        return None

    # -- the engine thread ----------------------------------------------------------------
    def on_event(self, ev) -> None:
        """Keep the newest tool pose for the worker (never waits)."""
        if not isinstance(ev, ToolPoseEvent):
            return
        with self._cv:
            if self._side is None:
                return
            if self._pending is not None:
                self.dropped += 1
            self._pending = ev
            self._cv.notify_all()

    # -- the worker -----------------------------------------------------------------------
    def _build(self) -> None:
        try:
            cache = self.cfg.resolve(self.a.cache_folder)
            self._assessor = Assessor.for_volume(self._volume, self.a, cache, self.cfg.threads.numba,
                                                 ct_hash=self._hash)
        except (AssessmentError, OSError, MemoryError) as exc:
            self._error = f"no live assessment: {exc}"
            log.warning("%s", self._error)
        finally:
            self._volume = None             # the map holds what it needs
            self._ready.set()

    def _run(self) -> None:
        thread_priority.background()          # yield the cores to the GUI and tracking threads
        if self._assessor is None:
            self._build()
        while True:
            with self._cv:
                while self._pending is None and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                ev, side, self._pending = self._pending, self._side, None
            try:
                out = self._live(side, ev)
            except Exception as exc:      # a failed query must not end the worker
                log.exception("live assessment failed")
                out = AssessmentEvent(self.clock(), side, "live", "error", f"{type(exc).__name__}: {exc}")
            if out is not None:
                self._last = out if out.status == "ok" else None
                self._publish(out)

    def _live(self, side, ev: ToolPoseEvent) -> Optional[AssessmentEvent]:
        if self._assessor is None:
            status, reason = "error", self._error
        elif ev.tip_pre is None or ev.axis_pre is None:
            status, reason = "not_tracked", "cannula or patient marker not tracked, or no registration"
        else:
            self.assessed += 1
            out = self._event(side, "live", ev.tip_pre, ev.axis_pre, ev.t)
            self._last_status = out.status
            return out
        if status == self._last_status:
            return None                     # said once per streak
        self._last_status = status
        return AssessmentEvent(self.clock(), side, "live", status, reason, t_pose=ev.t)

    def _event(self, side, kind: str, tip_pre, axis_pre, t_pose: float) -> AssessmentEvent:
        t0 = time.perf_counter()
        a = self._assessor.assess_from_tip(tip_pre, axis_pre)
        ms = (time.perf_counter() - t0) * 1e3
        common = dict(tip_pre=ro(tip_pre), planned_diameter_mm=self.a.planned_screw_diameter_mm,
                      tight_margin_mm=self.a.tight_margin_mm, verdict_length_mm=self.a.planned_screw_length_mm,
                      t_pose=float(t_pose), compute_ms=ms)
        if a is None:
            return AssessmentEvent(self.clock(), side, kind, "no_bone",
                                   f"the axis meets no bone within {self.a.entry_search_mm:g} mm of the tip",
                                   direction_pre=ro(axis_pre), **common)
        v = verdict(a, self.a)
        common.update(plan_deviation(self.plan_source(side) if self.plan_source and side else None, a))
        return AssessmentEvent(
            self.clock(), side, kind, "ok", "", v, VERDICT_COLOURS[v], MappingProxyType(a.by_length()),
            MappingProxyType({f"{r.length_mm:g}": round(r.narrowest_at_mm, 2) for r in a.results}),
            a.results, ro(np.asarray(a.entry)), ro(np.asarray(a.direction)), **common)
