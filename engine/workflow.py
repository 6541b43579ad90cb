"""The S2AI workflow state machine: per side AP -> Inlet -> Teardrop -> Drill -> Verify -> Done.

Within an imaging view the operator hunts (live DRR preview), captures (the shot is *pending*)
and accepts (on to the next view not yet accepted) or rejects (back to hunting). An accepted
view can be retaken; ``back`` revisits earlier steps; a side can be abandoned. Drilling starts
and ends by explicit events from the console and needs AP, inlet and teardrop accepted.

An exposure is never refused (the X-ray already happened): :meth:`Workflow.capture` always
records the shot; a new shot while one is pending rejects the pending one (``superseded``).
An accepted AP or inlet shot also serves the other side when ``share_bilateral_views`` is on
and that side has none: it then counts under both sides (once as an exposure).

Every other action raises :class:`WorkflowError` with the reason when refused; the console
asks first with :meth:`Workflow.allowed_actions` (action -> ``Allowed(ok, reason)``) and
enables its buttons from that. Every transition is a :class:`WorkflowEvent` delivered to
subscribers synchronously. Counts and timers: :mod:`engine.workflow_counts`.

Not thread-safe: call from one thread (the procedure thread). ``clock()`` returns seconds
(monotonic); tests inject a fake one.
"""

from __future__ import annotations

import time
from typing import Callable, Optional

from engine import workflow_counts
from engine.workflow_guards import GUARDS, default_view
from engine.workflow_model import (ACCEPTED, BILATERAL_VIEWS, PENDING, RECORDED, REJECTED, RETAKEN,
                                   SIDES, STEPS, VIEWS, Allowed, NamedActions, ShotRecord, ShotTag,
                                   SideState, WorkflowError, WorkflowEvent)

ACTIONS = ("capture", "accept", "reject", "retake", "back", "next", "start_drilling",
           "drilling_done", "select_side", "abandon_side", "select_view")


class Workflow(NamedActions):
    """Per-side workflow state, every shot's tag and status, phase timers."""

    def __init__(self, *, exposure_s: float = 0.1, share_bilateral_views: bool = True,
                 clock: Callable[[], float] = time.monotonic):
        self.exposure_s = float(exposure_s)
        self.share_bilateral_views = bool(share_bilateral_views)
        self.clock = clock
        self.sides = {s: SideState() for s in SIDES}
        self.active: Optional[str] = None
        self.shots: dict[str, ShotRecord] = {}
        self._listeners: list[Callable[[WorkflowEvent], None]] = []
        self._phase: Optional[tuple[str, str]] = None      # (side, phase) whose timer runs
        self._phase_since = 0.0
        self._now = 0.0

    @classmethod
    def from_config(cls, cfg, clock: Callable[[], float] = time.monotonic) -> "Workflow":
        return cls(exposure_s=cfg.xray.exposure_s,
                   share_bilateral_views=cfg.session.share_bilateral_views, clock=clock)

    # -- events ---------------------------------------------------------------------
    def subscribe(self, listener: Callable[[WorkflowEvent], None]) -> Callable[[], None]:
        """Call ``listener(event)`` for every transition; returns the unsubscribe function."""
        self._listeners.append(listener)
        return lambda: self._listeners.remove(listener)

    def _emit(self, kind: str, side=None, view=None, shot_id=None, detail: str = "") -> None:
        ev = WorkflowEvent(kind, self._now, side, view, shot_id, detail)
        for listener in list(self._listeners):
            listener(ev)

    # -- queries --------------------------------------------------------------------
    def side(self, side: Optional[str] = None) -> Optional[SideState]:
        s = side or self.active
        return self.sides[s] if s else None

    def view_state(self, side: Optional[str] = None) -> Optional[str]:
        """``hunting`` | ``pending`` | ``accepted`` for an imaging step; None otherwise."""
        s = self.side(side)
        if s is None or s.step not in VIEWS:
            return None
        return "pending" if s.pending else ("accepted" if s.step in s.accepted else "hunting")

    def tag_for_capture(self, purpose: Optional[str] = None, view: Optional[str] = None) -> ShotTag:
        """What a shot taken now is: the active side and its step's view (hunting), or in
        drill/verify/done the selected C-arm view (verification). ``purpose="calibration"``
        gives a side-less calibration shot."""
        s = self.side()
        if purpose == "calibration" or s is None:
            return ShotTag(None, None if purpose == "calibration" else view, purpose or "hunting")
        return ShotTag(self.active, view or default_view(s),
                       purpose or ("hunting" if s.step in VIEWS else "verification"))

    def can(self, action: str, arg: Optional[str] = None) -> Allowed:
        """Whether ``action`` (with its argument: a side or a view) is allowed now."""
        if action not in ACTIONS:
            raise ValueError(f"unknown workflow action {action!r}; one of {ACTIONS}")
        if action == "capture":
            return Allowed(True)
        reason = GUARDS[action](self, arg)
        return Allowed(reason is None, reason or "")

    def allowed_actions(self) -> dict[str, Allowed]:
        """action -> Allowed(ok, reason) for the console's buttons: every action with its
        default argument (``retake``: the step's view; ``abandon_side``: the active side;
        bare ``select_side``: whether any side may be selected), plus ``select_side:<side>``,
        ``abandon_side:<side>``, ``retake:<view>`` and ``select_view:<view>``."""
        out = {a: self.can(a) for a in ACTIONS}
        for s in SIDES:
            out[f"select_side:{s}"] = self.can("select_side", s)
            out[f"abandon_side:{s}"] = self.can("abandon_side", s)
        for v in VIEWS:
            out[f"retake:{v}"] = self.can("retake", v)
            out[f"select_view:{v}"] = self.can("select_view", v)
        out["select_side"] = Allowed(True) if any(out[f"select_side:{s}"].ok for s in SIDES) \
            else out[f"select_side:{SIDES[0]}"]
        return out

    def shots_in_use(self) -> tuple[str, ...]:
        """The shots anything still shows or computes with, in capture order: every side's
        accepted views and pending shot, and the latest shot of each side (a finished side's
        verification; side-less: the latest calibration shot). The others (rejected,
        superseded, retaken) are on disk and in the counts; nothing needs their pixels."""
        keep = {sid for s in self.sides.values() for sid in (*s.accepted.values(), s.pending) if sid}
        latest: dict = {}
        for rec in self.shots.values():
            latest[rec.tag.side] = rec.shot_id
        keep.update(latest.values())
        return tuple(sid for sid in self.shots if sid in keep)

    def counts(self, side: str) -> dict:
        """Per view: xrays, accepted, rejected, retaken, pending, superseded, shared,
        verification, by_purpose (see :func:`engine.workflow_counts.view_counts`)."""
        return workflow_counts.view_counts(self.shots.values(), side)

    def step_counts(self, side: Optional[str] = None) -> dict[str, int]:
        """Shots per step of a side (default: the active one), for the workflow bar."""
        return workflow_counts.step_counts(self.shots.values(), side or self.active)

    def phase_times(self, side: str, now: Optional[float] = None) -> dict[str, float]:
        """Seconds per phase (``hunting_<view>``, ``alignment``, ``drilling``,
        ``verification``), the running phase counted up to ``now`` (default: the clock)."""
        out = dict(self.sides[side].phase_s)
        if self._phase and self._phase[0] == side:
            t = self.clock() if now is None else now
            out[self._phase[1]] += max(0.0, t - self._phase_since)
        return out

    def summary(self, side: str, now: Optional[float] = None) -> dict:
        """The report's figures for one side (views, totals, fluoro time, phase times)."""
        return workflow_counts.side_summary(self, side, now)

    # -- actions --------------------------------------------------------------------
    def capture(self, shot_id: str, tag: Optional[ShotTag] = None,
                exposure_s: Optional[float] = None) -> ShotRecord:
        """Record an exposure (never refused). ``tag`` defaults to :meth:`tag_for_capture`.
        A shot for the active side's current step becomes its pending shot; any other (a
        calibration shot, no side selected, a tag not matching the step) is recorded
        without a decision. Raises ValueError only for a duplicate ``shot_id``."""
        if shot_id in self.shots:
            raise ValueError(f"shot {shot_id} was already captured")
        self._now = self.clock()
        tag = tag or self.tag_for_capture()
        s = self.sides[tag.side] if tag.side else None
        step = s.step if s else None
        rec = ShotRecord(shot_id, tag, self._now,
                         self.exposure_s if exposure_s is None else float(exposure_s), step=step)
        self.shots[shot_id] = rec
        if not self._decidable(tag):
            rec.status[tag.side] = RECORDED
            self._emit("shot_captured", tag.side, tag.view, shot_id, "recorded without a decision")
            return rec
        side = tag.side
        if s.pending:
            old = self.shots[s.pending]
            old.status[side], old.superseded = REJECTED, True
            self._emit("shot_superseded", side, old.tag.view, old.shot_id, f"superseded by shot {shot_id}")
        if s.step in VIEWS and s.step in s.accepted:
            self._unaccept(side, s.step, "a new exposure of an accepted view")
        rec.status[side], s.pending = PENDING, shot_id
        self._emit("shot_captured", side, tag.view, shot_id, "pending")
        self._update_phase()
        return rec

    def _decidable(self, tag: ShotTag) -> bool:
        s = self.sides[tag.side] if tag.side else None
        return (tag.purpose != "calibration" and s is not None and tag.side == self.active
                and (s.step not in VIEWS or tag.view == s.step))

    def do(self, action: str, arg: Optional[str] = None) -> None:
        """Run a refusable action by name (raises WorkflowError with the reason)."""
        if action == "capture" or action not in ACTIONS:
            raise ValueError(f"do() runs one of {ACTIONS[1:]}, not {action!r}")
        reason = GUARDS[action](self, arg)
        if reason is not None:
            raise WorkflowError(action, reason)
        self._now = self.clock()
        getattr(self, f"_do_{action}")(arg)
        self._update_phase()

    # -- effects --------------------------------------------------------------------
    def _do_accept(self, _):
        side, s = self.active, self.side()
        rec = self.shots[s.pending]
        rec.status[side], s.pending = ACCEPTED, None
        self._emit("shot_accepted", side, rec.tag.view, rec.shot_id)
        if s.step in VIEWS:
            s.accepted[s.step] = rec.shot_id
            self._share(side, s.step, rec)
            self._goto(side, s.first_unaccepted())

    def _share(self, side: str, view: str, rec: ShotRecord):
        other = SIDES[1 - SIDES.index(side)]
        o = self.sides[other]
        if not self.share_bilateral_views or view not in BILATERAL_VIEWS or o.abandoned or view in o.accepted:
            return
        o.accepted[view] = rec.shot_id
        rec.status[other], rec.shared = ACCEPTED, True
        self._emit("shot_shared", other, view, rec.shot_id, f"accepted on the {side} side, shown both sides")

    def _do_reject(self, _, side=None, detail=""):
        side = side or self.active
        s = self.sides[side]
        rec = self.shots[s.pending]
        rec.status[side], s.pending = REJECTED, None
        self._emit("shot_rejected", side, rec.tag.view, rec.shot_id, detail)

    def _unaccept(self, side: str, view: str, why: str):
        rec = self.shots[self.sides[side].accepted.pop(view)]
        rec.status[side] = RETAKEN
        self._emit("view_retaken", side, view, rec.shot_id, why)

    def _do_retake(self, view):
        view = view or default_view(self.side())
        self._unaccept(self.active, view, "retake")
        self._goto(self.active, view)

    def _do_back(self, _):
        self._goto(self.active, STEPS[STEPS.index(self.side().step) - 1])

    def _do_next(self, _):
        self._goto(self.active, STEPS[STEPS.index(self.side().step) + 1])

    def _do_start_drilling(self, _):
        self.side().drill = "drilling"
        self._emit("drilling_started", self.active)

    def _do_drilling_done(self, _):
        s = self.side()
        s.drill, s.drilled = "aligning", True
        self._emit("drilling_done", self.active)
        self._goto(self.active, "verify")

    def _do_select_side(self, side):
        s = self.sides[side]
        self.active, s.started = side, True
        self._emit("side_selected", side, s.step)
        if s.step in VIEWS and s.step in s.accepted:     # views shared by the other side
            self._goto(side, s.first_unaccepted())

    def _do_abandon_side(self, side):
        side = side or self.active
        s = self.sides[side]
        if s.pending:
            self._do_reject(None, side, "side abandoned")
        s.abandoned, s.drill = True, "aligning"
        if self.active == side:
            self.active = None
        self._emit("side_abandoned", side, s.step)

    def _do_select_view(self, view):
        self.side().carm_view = view
        self._emit("carm_view_selected", self.active, view)

    def _goto(self, side: str, step: str):
        s = self.sides[side]
        if step != s.step:
            s.step = step
            self._emit("step_changed", side, step)

    # -- timers ---------------------------------------------------------------------
    def _update_phase(self):
        """Stop the timer of the phase that ended and start the one now running."""
        s = self.side()
        cur = (self.active, workflow_counts.phase_of(s)) if s is not None else None
        cur = cur if cur and cur[1] else None
        if cur == self._phase:
            return
        if self._phase:
            old_side, old = self._phase
            self.sides[old_side].phase_s[old] += max(0.0, self._now - self._phase_since)
        self._phase, self._phase_since = cur, self._now
