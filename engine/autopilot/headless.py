"""The headless operator: the procedure script's :class:`~engine.autopilot.operator.Operator`
on a bare :class:`~engine.stack.Stack` (no Qt), on a simulated clock.

:class:`ManualClock` is the stack's clock (``build_stack(..., clock=clock)``): the engine
thread, the simulated OR, the C-arm, the procedure and the session all read it, and only
:meth:`HeadlessOperator.elapse` moves it — in steps of at most ``step_s``, waiting after
each until the engine thread has polled the tracker at the new time and published every
render it started (``Engine.wait_until_idle``). So the tracker's 60 Hz samples, the
watchdog, the rest detection that triggers the still preview (``drr.still_s``), the shots'
200 ms pose windows and the phase timers all see a continuous, modelled timeline, while a
10 s C-arm move costs a few milliseconds of real time. Runs are reproducible: the same
seed and config give the same timeline, shots and counts.

``act`` runs ``procedure.do(action, arg)`` and waits until the procedure's worker has
handled it; a refusal (the procedure's warning message) or a failure raises AutopilotError.
A registration from X-rays runs seconds of real CPU on its own worker while the simulated
clock stands still: :meth:`HeadlessOperator.wait_xray_registration` waits for it in real
time. Call the operator from one thread (the script's); the clock is thread-safe.
"""

from __future__ import annotations

import threading
import time
from typing import Optional

import numpy as np

from engine.autopilot.operator import AutopilotError
from engine.events import ErrorEvent, PreviewFrameEvent
from engine.kinematics import Tool
from engine.procedure import MessageEvent
from engine.procedure_events import GuidanceEvent
from engine.xray_registration_events import XrayRegistrationEvent

STEP_S = 0.5             # the longest clock step before the engine thread catches up
WAIT_S = 30.0            # real seconds an action or a catch-up may take before giving up
XRAY_REGISTRATION_WAIT_S = 300.0   # real seconds a registration from X-rays may take (2 shared cores)


class ManualClock:
    """A monotonic clock that moves only when told (seconds); thread-safe, callable."""

    def __init__(self, start: float = 0.0):
        self._t = float(start)
        self._lock = threading.Lock()

    def __call__(self) -> float:
        with self._lock:
            return self._t

    def advance(self, seconds: float) -> float:
        """Move on by ``seconds`` (≥ 0); returns the new time."""
        if not seconds >= 0:
            raise ValueError(f"a clock only moves forward, not by {seconds!r} s")
        with self._lock:
            self._t += float(seconds)
            return self._t


class HeadlessOperator:
    """Drives ``stack`` (started, built with ``clock``) for the procedure script."""

    def __init__(self, stack, clock: ManualClock, *, step_s: float = STEP_S, wait_s: float = WAIT_S):
        self.stack, self.clock = stack, clock
        self.step_s, self.wait_s = float(step_s), float(wait_s)
        self.sim_or = stack.sim_or
        cfg = stack.cfg
        self.tool = Tool(cfg.tool.tip_mm, cfg.tool.n_tool)
        self.preview_K = np.asarray(stack.preview_K)
        self._roles = {"carm": cfg.markers.carm, "patient": cfg.markers.patient, "tool": cfg.markers.tool}
        self._lock = threading.Lock()
        self._frame: Optional[PreviewFrameEvent] = None
        self._guidance: Optional[GuidanceEvent] = None
        self._xray_registration: Optional[XrayRegistrationEvent] = None
        self._errors: list[str] = []
        self._warnings: list[str] = []
        self._unsub = [stack.engine.subscribe(self._on_engine), stack.procedure.subscribe(self._on_procedure)]

    def close(self) -> None:
        """Stop listening to the stack (idempotent)."""
        for u in self._unsub:
            u()
        self._unsub = []

    # -- events (engine / procedure threads) ---------------------------------------------
    def _on_engine(self, ev) -> None:
        if isinstance(ev, PreviewFrameEvent):
            with self._lock:
                self._frame = ev

    def _on_procedure(self, ev) -> None:
        if isinstance(ev, GuidanceEvent):
            with self._lock:
                self._guidance = ev
        elif isinstance(ev, XrayRegistrationEvent):
            with self._lock:
                self._xray_registration = ev
        elif isinstance(ev, ErrorEvent):
            with self._lock:
                self._errors.append(f"{ev.where}: {ev.message}")
        elif isinstance(ev, MessageEvent) and ev.level != "info":
            with self._lock:
                self._warnings.append(ev.text)

    # -- the Operator interface ----------------------------------------------------------
    def act(self, action: str, arg=None):
        """Do ``action``; ``confirm`` takes the answer (e.g. "capture", "left") to the open question."""
        proc = self.stack.procedure
        with self._lock:
            n_err, n_warn = len(self._errors), len(self._warnings)
        if action == "confirm":
            q = proc.state().confirm
            if q is None:
                raise AutopilotError("no question to answer")
            arg = {"id": q.id, "answer": arg}
        proc.do(action, arg)
        if not proc.wait_until_idle(self.wait_s):
            raise AutopilotError(f"the procedure did not handle {action!r} within {self.wait_s:g} s")
        with self._lock:
            errors, warnings = self._errors[n_err:], self._warnings[n_warn:]
        if errors:
            raise AutopilotError(f"{action} failed: {errors[0]}")
        if warnings and action not in ("capture", "confirm"):   # a capture's warning: the shot is flagged
            raise AutopilotError(f"{action} refused: {warnings[0]}")
        st = proc.state()
        if st.capture_stopped:
            raise AutopilotError(f"capture stopped: {st.capture_stopped}")
        return st

    def state(self):
        proc = self.stack.procedure
        if proc.state() is None and not proc.wait_until_idle(self.wait_s):   # just started
            raise AutopilotError("the procedure published no state")
        return proc.state()

    def now(self) -> float:
        return self.clock()

    def elapse(self, seconds: float) -> None:
        left = float(seconds)
        while left > 1e-9:
            dt = min(self.step_s, left)
            self.clock.advance(dt)
            left -= dt
            if not self.stack.engine.wait_until_idle(self.wait_s):
                raise AutopilotError(f"the engine thread did not catch up within {self.wait_s:g} s")

    def preview(self):
        with self._lock:
            ev = self._frame
        return ev if ev is not None and ev.still else None

    def guidance(self) -> Optional[GuidanceEvent]:
        """The GuidanceEvent the console shows now (the move left to the view), or None."""
        with self._lock:
            return self._guidance

    def registered(self) -> bool:
        """Whether the CT is registered to the patient marker now (the status bar says it)."""
        return self.stack.registration.get().known

    def xray_registration(self) -> Optional[XrayRegistrationEvent]:
        """The registration from X-rays on screen now (its last status event), or None."""
        with self._lock:
            return self._xray_registration

    def wait_xray_registration(self, timeout_s: float = XRAY_REGISTRATION_WAIT_S) -> XrayRegistrationEvent:
        """Wait (real time; the simulated clock stands still) until the registration from
        X-rays started last has ended ("done", "failed", "cancelled") and the console shows
        it; returns that event. AutopilotError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            ev = self.xray_registration()
            if ev is not None and ev.status != "running":
                break
            if time.monotonic() > deadline:
                raise AutopilotError(f"the registration from X-rays did not end within {timeout_s:g} s")
            self.pause_real(0.05)
        if not self.stack.procedure.wait_until_idle(self.wait_s):
            raise AutopilotError("the procedure did not publish the registration's result")
        return ev

    def pause_real(self, seconds: float) -> None:
        """Let ``seconds`` of real time pass (the console's operator processes Qt events)."""
        time.sleep(seconds)

    def shot(self, shot_id: str):
        return self.stack.procedure.shots.get(shot_id)

    def tracked(self, role: str):
        st = self.stack.engine.states.status(self._roles[role])
        return st.T if st.state == "ok" else None
