"""The procedure's planning: load, pick or compute a side's plan, on a worker of its own.

:class:`PlanningService` runs the planning actions queued by the procedure (``plan_load``,
``plan_pick``, ``plan_auto``, ``plan_set``, ``plan_slices``) on its "planning" thread, so an
automatic plan (seconds, with the wait for the distance map) never holds up an exposure.
Each result is *set* on the plans' owner (``engine.plan_state.CurrentPlans``), which the
procedure journals; every change of the owner comes back here and is published as a
:class:`PlanEvent` (angles, length, and the 60 / 90 mm safe diameters once the
assessor is built) and, for the sides whose slices the console shows, as a new pair of
reformatted slices (``engine.plan_slices``). A click on a slice arrives as pixels with the
slices' id and is mapped back to a CT point here. ``publish`` is called on the worker.
"""

from __future__ import annotations

import hashlib
import logging
import queue
import threading
import time
from pathlib import Path
from types import MappingProxyType
from typing import Callable, Optional

import numpy as np

from engine.assessment import AssessmentError
from engine.events import ro
from engine.markups import MarkupsError
from engine.plan_events import PlanEvent, PlanProgressEvent, PlanSlicesEvent
from engine.plan_slices import reformat
from engine.plan_state import SIDES, CurrentPlans, PlanError, PlanInfo
from engine.planning import auto_plan, load_plan, s2ai_direction, trajectory_angles
from engine import thread_priority
from engine.work_queue import WorkQueue

log = logging.getLogger(__name__)
ACTIONS = ("plan_load", "plan_pick", "plan_auto", "plan_set", "plan_slices")
WAIT_FOR_MAP_S = 60.0            # how long a task waits for the distance map being built
DEFAULT_ANGLES = (35.0, 25.0)    # lateral, caudal: the middle of the S2AI priors (DESIGN.md)
DEFAULT_DEPTH_MM = 100.0         # a picked plan's other end this far along the default axis


class PlanningService:
    """``ct``: the session's ``LoadedCT`` (None: no planning, every action says so);
    ``plans`` the owner; ``assessor(timeout)`` -> Assessor or None (``LiveAssessment.assessor``);
    ``publish`` the procedure's. Construct, ``start()``, ``do(action, arg)`` from any
    thread, ``stop()``."""

    def __init__(self, ct, plans: CurrentPlans, publish: Callable, assessor: Callable,
                 clock: Callable[[], float] = time.monotonic):
        self.ct, self.plans, self._publish, self._assessor, self.clock = ct, plans, publish, assessor, clock
        self._work = WorkQueue()
        self._thread: Optional[threading.Thread] = None
        self._stopping = threading.Event()
        self._watched: set[str] = set()
        self._slices: dict[str, PlanSlicesEvent] = {}
        self._slices_ids = 0
        self._undescribed: set[str] = set()      # sides published before the assessor was built
        self._unsub: Callable[[], None] = lambda: None

    # -- plumbing ---------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is None:
            self._stopping.clear()
            self._unsub = self.plans.subscribe(lambda info: self._put(("_changed", info)))
            self._thread = threading.Thread(target=self._run, name="planning", daemon=True)
            self._thread.start()
            self._put(("_initial", None))

    def stop(self, timeout: float = 2.0) -> bool:
        self._unsub()
        if self._thread is None:
            return True
        self._stopping.set()
        self._work.end()
        self._thread.join(timeout)      # an automatic plan under way finishes first (< 1 s)
        ok = not self._thread.is_alive()
        self._thread = None
        return ok

    def do(self, action: str, arg=None) -> None:
        """Queue a planning action (see the module doc; ``arg`` a dict with ``side``). Any thread."""
        self._put((action, arg))

    def _put(self, item) -> None:
        self._work.put(item)

    def wait_until_idle(self, timeout: float = 30.0) -> bool:
        return self._work.wait_until_idle(timeout)

    def _run(self) -> None:
        thread_priority.background()          # yield the cores to the GUI and tracking threads
        while True:
            try:
                item = self._work.get(0.2)
            except queue.Empty:
                item = False
            if item is None:
                return
            try:
                if item:
                    self._execute(*item)
                if self._undescribed and self._assessor(0.0) is not None:
                    for side in sorted(self._undescribed):
                        self._describe(side)          # its diameters, now the map is built
            except Exception as exc:      # never a silently dead worker
                log.exception("planning step failed")
                side = (item[1] or {}).get("side", "") if item and isinstance(item[1], dict) else ""
                self._progress(side, item[0] if item else "", f"{type(exc).__name__}: {exc}", ok=False)
            finally:
                if item:
                    self._work.done()

    def _execute(self, action: str, arg) -> None:
        if action == "_initial":
            for side in SIDES:
                self._describe(side)
            return
        if action == "_changed":
            self._describe(arg.side)
            if arg.side in self._watched:
                self._publish_slices(arg.side)
            return
        arg = dict(arg) if isinstance(arg, dict) else {"side": arg}
        side = arg.get("side")
        task = action.removeprefix("plan_")
        if action not in ACTIONS:
            raise ValueError(f"unknown planning action {action!r}")
        if side not in SIDES:
            self._progress(str(side), task, f"side must be 'left' or 'right', not {side!r}", ok=False)
            return
        if self.ct is None:
            self._progress(side, task, "no CT: plans are made on the CT", ok=False)
            return
        try:
            if action == "plan_slices":
                if not arg.get("watch", True):
                    self._watched.discard(side)       # the dialog closed: no more slices
                    return
                self._watched.add(side)
                self._publish_slices(side)
            elif action == "plan_load":
                self._load(side, arg)
            elif action == "plan_pick":
                self._pick(side, arg)
            elif action == "plan_auto":
                self._auto(side)
            else:
                self._set(side, arg.get("entry"), arg.get("target"), "script", task="set")
        except (PlanError, MarkupsError, AssessmentError) as exc:
            self._progress(side, task, str(exc), ok=False)

    # -- the actions ------------------------------------------------------------------------
    def _load(self, side: str, arg: dict) -> None:
        path = str(arg.get("path") or "")
        plan = load_plan(path)                     # MarkupsError: one line, the file and why
        digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
        self._set(side, plan.entry, plan.target, "file", name=plan.name,
                  details={"file": path, "sha256": digest}, task="load")

    def _pick(self, side: str, arg: dict) -> None:
        shown = self._slices.get(side)
        if shown is None or arg.get("slices_id") != shown.slices_id:
            raise PlanError(side, "the slices changed since that click: click again on the new ones")
        which = arg.get("point")
        if which not in ("entry", "target"):
            raise PlanError(side, f"a click sets the 'entry' or the 'target', not {which!r}")
        sl = next((s for s in shown.slices if s.name == arg.get("slice")), None)
        if sl is None:
            raise PlanError(side, f"no slice named {arg.get('slice')!r}")
        try:
            p = sl.point(float(arg["u"]), float(arg["v"]))
        except (KeyError, TypeError, ValueError):
            raise PlanError(side, "a click needs pixel coordinates u and v") from None
        cur = self.plans.get(side)
        if cur is None:                       # the first click: the default S2AI axis through it
            d = s2ai_direction(side, *DEFAULT_ANGLES)
            entry, target = (p, p + DEFAULT_DEPTH_MM * d) if which == "entry" else (p - DEFAULT_DEPTH_MM * d, p)
        else:
            entry, target = (p, cur.target) if which == "entry" else (cur.entry, p)
        self._set(side, entry, target, "picked", name=f"S2AI {side} (picked)",
                  details={"picked": which, "slice": sl.name, "uv": [round(float(arg["u"]), 3),
                                                                     round(float(arg["v"]), 3)]}, task="pick")

    def _set(self, side, entry, target, source, *, name="", details=None, task="set") -> PlanInfo:
        """Assess the plan (waiting for the distance map) and set it on the owner."""
        a = self._wait_assessor(side, task)
        clearance, extra = None, {}
        if a is not None:
            r = a.assess(entry, target, (90.0,)).results[0]
            clearance = r.min_clearance_mm
            extra = {"max_safe_diameter_mm": a.assess(entry, target).by_length()}
        info = self.plans.set(side, entry, target, source, clearance, name or f"S2AI {side} ({source})",
                              {**(details or {}), **extra})
        said = "" if clearance is None else f", clearance {clearance:.1f} mm"
        self._progress(side, task, f"{side} plan set ({source}){said}", ok=True)
        return info

    def _auto(self, side: str) -> None:
        seed, aim, why = self._seed(side)
        if seed is None:
            raise PlanError(side, why)
        a = self._wait_assessor(side, "auto")
        if a is None:
            raise PlanError(side, "the distance map is not built: no automatic plan")
        ap = auto_plan(a, side, seed, aim, progress=lambda f, text: self._progress(side, "auto", text, f))
        res = ap.to_json()
        info = self.plans.set(side, ap.plan.entry, ap.plan.target, "auto", ap.clearance_mm, ap.plan.name,
                              {k: res[k] for k in ("lateral_deg", "caudal_deg", "max_safe_diameter_mm",
                                                   "evaluations", "seconds")} | {"seed": [round(float(v), 3)
                                                                                      for v in seed]})
        d = ap.assessment.by_length()
        self._progress(side, "auto", f"automatic {side} plan: clearance {ap.clearance_mm:.1f} mm, Ø max "
                                     + ", ".join(f"{k} mm {v:.1f}" for k, v in d.items())
                       + f" ({ap.evaluations} trajectories, {ap.seconds:.1f} s)", ok=True,
                       result=MappingProxyType({**res, "version": info.version}))

    def _seed(self, side: str):
        """(entry seed, aim, why not): the phantom's design beside the S1-S2 foramina and its
        AIIS; else the side's current plan (its entry and target)."""
        if (self.ct.volume.meta or {}).get("format") == "phantom":
            from engine.ct.phantom import PHANTOM_LANDMARKS, s2ai_entry_seed

            return s2ai_entry_seed(side), PHANTOM_LANDMARKS[f"aiis_{side}"], ""
        cur = self.plans.get(side)
        if cur is not None:
            return np.asarray(cur.entry), np.asarray(cur.target), ""
        return None, None, ("no entry to start from: load a plan or click an entry beside the S1-S2 "
                            "foramina first, then compute the automatic plan")

    def _wait_assessor(self, side: str, task: str):
        """The assessor, waiting up to WAIT_FOR_MAP_S for it (a stop ends the wait)."""
        a = self._assessor(0.0)
        if a is None:
            self._progress(side, task, "waiting for the CT's distance map ...", 0.0)
            deadline = time.monotonic() + WAIT_FOR_MAP_S
            while a is None and not self._stopping.is_set() and time.monotonic() < deadline:
                a = self._assessor(0.2)
        return a

    # -- publishing ---------------------------------------------------------------------------
    def _progress(self, side, task, text, fraction=None, *, ok=True, result=None) -> None:
        done = fraction is None
        self._publish(PlanProgressEvent(self.clock(), side, task, 1.0 if done else float(fraction), text,
                                        done, ok, result))

    def _describe(self, side: str) -> None:
        """Publish the side's PlanEvent (its diameters when the assessor is built)."""
        info = self.plans.get(side)
        if info is None:
            self._undescribed.discard(side)
            self._publish(PlanEvent(self.clock(), side, False, reason=f"no plan for the {side} side"))
            return
        a = self._assessor(0.0)
        diam = None
        if a is not None:
            diam = MappingProxyType(a.assess(info.entry, info.target).by_length())
            self._undescribed.discard(side)
        else:
            self._undescribed.add(side)
        lat, cau = trajectory_angles(info.entry, info.target)
        self._publish(PlanEvent(self.clock(), side, True, ro(info.entry), ro(info.target), info.source, info.name,
                                info.clearance_mm, lat, cau, info.length_mm, diam, info.version, info.details))

    def _publish_slices(self, side: str) -> None:
        info = self.plans.get(side)
        if info is not None:
            entry, target, version = np.asarray(info.entry), np.asarray(info.target), info.version
        else:                                  # a default axis from the CT's centre to click on
            entry = self.ct.volume.center_lps()
            target = entry + DEFAULT_DEPTH_MM * s2ai_direction(side, *DEFAULT_ANGLES)
            version = -1
        self._slices_ids += 1
        ev = PlanSlicesEvent(self.clock(), side, reformat(self.ct.volume, entry, target), self._slices_ids,
                             version, info is None)
        self._slices[side] = ev
        self._publish(ev)
