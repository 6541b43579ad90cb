"""Wires the running engine stack to the main window: events in, operator actions out.

The console only paints. Every decision and every projection is the engine's: buttons are
enabled from ``ProcedureState.allowed``; images arrive as displayed (``shown``) with their
edge labels and 3D frusta; the live cannula arrives as overlays per shot
(``OverlayEvent``); the side check as a ``SideCheckEvent``; questions as a
``ConfirmRequest`` answered with a button of the confirm bar (never a modal dialog);
"Register from X-rays" in its non-modal dialog (``console.dialogs.xray_registration``).
Clicks become ``procedure.do(action)``; the demo controls send commands to ``stack.sim``.
Events arrive through the :class:`EngineBridge` on the GUI thread; high-rate ones are
coalesced so the GUI never falls behind. GUI thread only.
"""

from __future__ import annotations

import time

import numpy as np
from PySide6.QtCore import QObject, QTimer, Signal

from console.bridge import EngineBridge
from console.dialogs.planning_link import PLAN_EVENTS, PlanningLink
from console.main_window import SHOT_VIEWS, MainWindow
from console.panels.pacer import Pacer
from console.panels.unchanged import set_text
from engine.events import ErrorEvent, PreviewFrameEvent, PreviewStatusEvent, ToolPoseEvent, TrackingEvent
from engine.procedure_events import (AssessmentEvent, GuidanceEvent, MessageEvent, OverlayEvent, ProcedureState,
                                     RegistrationEvent, ShotEvent, ShotsReleasedEvent, SideCheckEvent,
                                     StoredViewEvent, TargetViewEvent)
from engine.workflow_model import VIEW_NAMES
from engine.xray_registration_events import XrayRegistrationEvent, XrayRegistrationProgress

CANNULA_REDRAW_MM, CANNULA_REDRAW_DEG = 1.0, 0.5   # 3D cannula redrawn beyond tracker noise (paint budget)
# numbers that change with every frame (fps, render time, latency, the tracker's clock) are
# written at most this often: readable, and not a label re-layout 30-60 times a second
READOUT_HZ = 4.0
OVERLAY_HZ = 30.0    # the live trajectory on the shots repaints at most this often (the latest always)
SLIDERS_HZ = 10.0    # the demo dock's C-arm sliders follow a scripted move this often (tracking events keep coming)
STATE_COLORS = {"ok": "#5fd37a", "stale": "#e8b03a", "lost": "#ff5a5a"}
UNREGISTERED = "CT not registered to the patient marker: no DRR preview, no CT in 3D"
PREVIEW_BANNERS = {"frozen": "Preview frozen: {reason}", "no_registration":
                   "CT not registered to the patient marker: no DRR preview",
                   "no_renderer": "No DRR renderer: {reason}", "error": "Preview error: {reason}"}


def summary_html(summaries) -> str:
    """The finished sides' figures (X-rays per view, verification, time) as a small table."""
    if not summaries:
        return ""
    rows = []
    for side, sm in summaries.items():
        v = sm["views"]
        cells = "".join(f"<td>{VIEW_NAMES[k]} <b>{v[k]['xrays']}</b></td>" for k in ("ap", "inlet", "teardrop"))
        verif = sum(v[k]["verification"] for k in v)
        rows.append(f"<tr><td colspan=3><b>{side.upper()} done</b> · {sm['total_xrays']} X-rays "
                    f"({verif} verification) · {sm['total_time_s'] / 60:.1f} min</td></tr><tr>{cells}</tr>")
    return "<table cellspacing=6>" + "".join(rows) + "</table>"


class GuiBlockMeter(QObject):
    """Longest gap between 10 ms timer ticks on the GUI thread: how long the GUI was blocked."""

    def __init__(self, parent=None, interval_ms: int = 10):
        super().__init__(parent)
        self.interval_s = interval_ms / 1000
        self.max_block_s = 0.0
        self._last = time.perf_counter()
        self._timer = QTimer(self)
        self._timer.timeout.connect(self._tick)
        self._timer.start(interval_ms)

    def _tick(self):
        now = time.perf_counter()
        self.max_block_s = max(self.max_block_s, now - self._last - self.interval_s)
        self._last = now

    def reset(self):
        self.max_block_s = 0.0
        self._last = time.perf_counter()


class ConsoleController(QObject):
    """Attach a started-or-not :class:`engine.stack.Stack` to a :class:`MainWindow`.
    ``first_preview`` fires when the first DRR preview is on screen."""

    first_preview = Signal()

    def __init__(self, win: MainWindow, stack, parent=None):
        super().__init__(parent or win)
        self.win, self.stack, self.cfg = win, stack, stack.cfg
        self.shots: dict[str, ShotEvent] = {}
        self.shown: dict[str, str | None] = {k: None for k, _ in SHOT_VIEWS}
        self.pending_shown: str | None = None
        self.state: ProcedureState | None = None
        self.markers = {}
        self.side_mismatch: str | None = None
        self.overlays: OverlayEvent | None = None
        self.frames = 0
        self.overlay_events = 0           # OverlayEvents received (the benchmarks' count)
        self._overlay_pacer = Pacer(OVERLAY_HZ, lambda _ev: self._paint_overlays(), self)
        self.registered = bool(stack.registration.get().known)     # RegistrationEvent keeps it
        self._fps_t0, self._fps_n, self.fps = time.perf_counter(), 0, 0.0
        self._last_3d = self._last_tool_3d = 0.0
        self._last_readout = self._last_clock_readout = self._last_joints_shown = 0.0
        self._shown_still = None
        self._drawn_tool = None
        self._shown_joints = None
        win.view3d.set_max_rate(self.cfg.ui.view3d_max_hz, self.cfg.ui.view3d_multisamples)
        self.block_meter = GuiBlockMeter(self)
        b = self.bridge = EngineBridge(coalesce=(TrackingEvent, ToolPoseEvent, PreviewFrameEvent, ProcedureState,
                                                 OverlayEvent, GuidanceEvent, AssessmentEvent,
                                                 XrayRegistrationProgress))
        b.error_handler = lambda msg: self.win.show_banner(f"Console error: {msg}")
        for kind, slot in ((TrackingEvent, self.on_tracking), (ToolPoseEvent, self.on_tool),
                           (PreviewFrameEvent, self.on_preview), (PreviewStatusEvent, self.on_preview_status),
                           (ProcedureState, self.on_state), (ShotEvent, self.on_shot),
                           (ShotsReleasedEvent, self.on_shots_released),
                           (OverlayEvent, self.on_overlays), (SideCheckEvent, self.on_side_check),
                           (RegistrationEvent, self.on_registration), (MessageEvent, self.on_message),
                           (GuidanceEvent, self.on_guidance), (AssessmentEvent, self.on_assessment),
                           (TargetViewEvent, self.on_target_view), (StoredViewEvent, self.on_stored_view),
                           (ErrorEvent, self.on_error),
                           (XrayRegistrationProgress, lambda ev: self.win.xray_dialog.show_progress(ev)),
                           (XrayRegistrationEvent, self.on_xray_registration)):
            b.on(kind, slot)
        self.planning = PlanningLink(win, stack.procedure, stack.session.folder)    # File > Plan…
        for kind in PLAN_EVENTS:
            b.on(kind, self.planning.on_event)
        self._unsub = [stack.engine.subscribe(b.post), stack.procedure.subscribe(b.post)]
        self._links = []          # window signals -> this controller: cut on detach (a new stack, a new controller)
        self._link(win.workflow_bar.action, self.on_action)
        self._link(win.plan_requested, lambda: self.planning.open(self.state.side if self.state else None))
        self._link(win.workflow_bar.side_selected, lambda s: self.stack.procedure.do("select_side", s))
        self._link(win.confirm_bar.answered,
                   lambda rid, answer: self.stack.procedure.do("confirm", {"id": rid, "answer": answer}))
        self._link(win.register_xray_requested, self.open_xray_registration)
        self._link(win.xray_dialog.action, self.stack.procedure.do)
        self._show_register_button()
        for key, button in win.return_buttons.items():
            self._link(button.clicked, lambda _=False, k=key: self.stack.procedure.do("return_to", None if k == "end" else k))
        self.target_view: TargetViewEvent | None = None
        self.stored_view: StoredViewEvent | None = None
        self.verdict_colour: str | None = None
        self.backend = stack.projector.backend if stack.projector else "—"
        win.render_label.setText(f"DRR {self.backend}")
        if win.demo_controls is not None and stack.sim is not None:
            dc = win.demo_controls
            self._link(dc.carm_changed, self.on_carm_controls)
            self._link(dc.tool_changed, self.on_tool_controls)
            self._link(dc.faults_changed, lambda f: self.stack.sim.set_faults(**f))
            self.on_carm_controls(dc.carm())
            self.on_tool_controls(dc.tool())

    def _link(self, signal, slot) -> None:
        signal.connect(slot)
        self._links.append((signal, slot))

    def detach(self):
        for u in self._unsub:
            u()
        self._unsub = []
        for signal, slot in self._links:
            signal.disconnect(slot)
        self._links = []
        self.planning.detach()
        self.block_meter._timer.stop()
        self._overlay_pacer.cancel()      # a held overlay of this stack must not paint over the next one's

    # -- operator actions ---------------------------------------------------------------
    def on_action(self, name: str):
        self.stack.procedure.do(name)

    def open_xray_registration(self):
        """Show the registration dialog (non-modal) and start a run when one may start."""
        d = self.win.xray_dialog
        d.show()
        d.raise_()
        if self.state is not None and self.state.allowed.get("register_xray", (False, ""))[0]:
            self.stack.procedure.do("register_xray")

    def on_xray_registration(self, ev: XrayRegistrationEvent):
        d = self.win.xray_dialog
        d.show_event(ev)
        if self.state is not None:
            d.update_allowed(self.state.allowed)
        if ev.status == "running":
            d.show()
        elif ev.status == "accepted":
            d.hide()                       # done: the status bar and the live DRR show the registration
        self._show_register_button()

    def _show_register_button(self):
        """The left column's "Register from X-rays" while it is the way on: the CT not
        registered, or a run going or waiting for a decision; else File menu / Ctrl+R only
        (on a 1280 x 800 screen the button would push the C-arm guidance out of view)."""
        pending = self.win.xray_dialog.run_status in ("running", "done")
        self.win.register_button.setVisible(not self.registered or pending)

    def on_carm_controls(self, joints: dict):
        r = self.stack.sim.set_carm(**joints)
        if not r.ok:
            self.win.status_text.setText(r.message)

    def on_tool_controls(self, c: dict):
        """Cannula from the demo sliders, around the selected side's planned entry."""
        side = (self.state.side if self.state and self.state.side else "left")
        r = self.stack.sim.place_cannula(side, **c)
        if not r.ok:
            self.win.status_text.setText(r.message)

    # -- engine events ------------------------------------------------------------------
    def on_state(self, st: ProcedureState):
        side_changed = self.state is None or st.side != self.state.side
        self.state = st
        if side_changed and st.side and self.win.demo_controls is not None and self.stack.sim is not None:
            self.on_tool_controls(self.win.demo_controls.tool())     # the demo cannula goes to that side
        self.win.header.show_state(st)
        self.win.set_focus(st.focus)
        self.win.workflow_bar.update_state(dict(st.allowed), st.side, st.step, dict(st.step_counts))
        self.win.confirm_bar.ask(st.confirm)
        self.win.xray_dialog.update_allowed(st.allowed)
        ok, why = st.allowed.get("register_xray", (False, ""))
        self.win.register_button.setToolTip(self.win.register_button.toolTip().split("\n")[0]
                                            + ("" if ok else f"\n{why}"))
        self.win.summary.setText(summary_html(st.summaries))
        for key, button in self.win.return_buttons.items():
            ok, why = st.allowed.get("return_to" if key == "end" else f"return_to:{key}", (False, "not available"))
            button.setEnabled(bool(ok))
            button.setToolTip(button.toolTip().split("\n")[0] + ("" if ok else f"\n{why}"))
        safe = (st.safe_diameters or {}).get(st.side) if st.side else None
        safe = {k: v for k, v in dict(safe).items() if v} if safe else None
        self.win.assessment.show_achieved(safe)
        if st.focus != "views":
            self.win.assessment.hide()
        elif safe:
            self.win.assessment.show()
        view = st.step if st.step in VIEW_NAMES else None
        where = f"{VIEW_NAMES.get(view, '—').upper()} · {st.side.upper()}" if st.side else "select a side"
        self.win.drr_panel.set_state("live", f"LIVE DRR · {where}")
        accepted = dict(st.accepted.get(st.side, {})) if st.side else {}
        for key, _ in SHOT_VIEWS:
            sid = accepted.get(key)
            if sid != self.shown[key]:
                self._show_shot(key, sid)
            elif sid is not None:                 # the same shot, another side: its caption follows
                self.win.shot_panels[key].set_state("accepted", self._accepted_caption(key, sid))
        p = self.win.pending_panel
        last = [e for e in self.shots.values() if e.side == st.side]
        if st.pending and st.pending in self.shots:
            self._show_pending(self.shots[st.pending])
        elif st.step == "done" and last:
            self._show_pending(last[-1], caption="LAST SHOT")  # the side's verification, kept in view
            p.set_banner(st.prompt, "warn")                    # the engine's words: this side, or both
        elif not st.pending:
            self._show_reference()
        if st.capture_stopped:
            self.win.show_banner(f"Capture stopped: {st.capture_stopped}")
        self._overlay_pacer.offer(self.overlays, at_once=True)     # the shots in view changed: now

    def pending_panel_clear(self):
        p = self.win.pending_panel
        self.pending_shown = None
        p.clear_image()
        p.set_overlay(None)
        p.set_state("empty", "PENDING SHOT")
        p.set_banner("No pending shot — Capture when the preview looks right", "warn")
        p.info.setText("")

    def _show_reference(self):
        """No pending shot: beside the live preview, the stored X-ray being returned to, or
        the target view's DRR (what the view should look like), else nothing."""
        p = self.win.pending_panel
        sv, tv = self.stored_view, self.target_view
        if sv is not None and sv.shot is not None:
            self.pending_shown = sv.shot.shot_id
            self._put_image(p, sv.shot)
            p.set_state("last", f"STORED {(sv.view or '').upper()} · shot {sv.shot_id} · no exposure needed")
            p.set_banner(None)
            p.info.setText("guide the C-arm back: the moves are in the left column")
        elif tv is not None and tv.image is not None:
            self.pending_shown = None
            p.set_image(tv.shown if tv.shown is not None else tv.image)
            p.set_orientation(dict(tv.labels) if tv.labels else None)
            p.set_overlay(None)
            p.set_state("last", f"TARGET {VIEW_NAMES.get(tv.view, tv.view or '').upper()} · DRR (not an X-ray)")
            p.set_banner(None)
            p.info.setText("what the view should look like")
        else:
            self.pending_panel_clear()
            if tv is not None and tv.reason:
                p.info.setText(f"no target view: {tv.reason}")

    def on_target_view(self, ev: TargetViewEvent):
        self.target_view = ev if ev.view is not None else None
        if self.state is not None and not self.state.pending:
            self._show_reference()

    def on_stored_view(self, ev: StoredViewEvent):
        self.stored_view = ev if ev.shot is not None else None
        if self.state is not None and not self.state.pending:
            self._show_reference()

    def on_guidance(self, ev: GuidanceEvent):
        if self.state is not None and self.state.focus == "views" and ev.mode != "return":
            self.win.guidance.clear()
            return
        self.win.guidance.show_event(ev)

    def on_assessment(self, ev: AssessmentEvent):
        if ev.kind != "live":
            return
        if self.state is None or self.state.focus != "views":
            return
        self.win.assessment.show_event(ev)

    def on_shot(self, ev: ShotEvent):
        self.shots[ev.shot_id] = ev
        if ev.refreshed:                   # a new registration: its labels and 3D frustum, not a new shot
            for key, sid in self.shown.items():
                if sid == ev.shot_id:
                    self._show_shot(key, sid)
            if self.pending_shown == ev.shot_id:
                self._put_image(self.win.pending_panel, ev)
            return
        self._show_pending(ev)

    def on_shots_released(self, ev: ShotsReleasedEvent):
        for sid in ev.shot_ids:            # the engine let go of them: their images are on disk
            self.shots.pop(sid, None)

    def _show_pending(self, ev: ShotEvent, caption: str = "PENDING — NOT ACCEPTED"):
        p = self.win.pending_panel
        self.pending_shown = ev.shot_id
        self._put_image(p, ev)
        where = " · ".join(x.upper() for x in (VIEW_NAMES.get(ev.view, ev.view or ""), ev.side or "") if x)
        p.set_state("last" if caption == "LAST SHOT" else "pending", f"{caption} · {where}" if where else caption)
        p.info.setText(f"shot {ev.shot_id} · {ev.purpose}" + ("" if ev.overlay_ok else " · flagged: no overlay"))
        notes = ([] if ev.overlay_ok else [("; ".join(ev.reasons) or "not anchored")]) + list(ev.warnings)
        p.set_banner("; ".join(notes) or None, "warn")

    def _show_shot(self, key: str, sid: str | None):
        p = self.win.shot_panels[key]
        self.shown[key] = sid
        ev = self.shots.get(sid) if sid else None
        name = dict(SHOT_VIEWS)[key].upper()
        if ev is None:
            p.clear_image()
            p.set_overlay(None)
            p.set_state("empty", name)
            p.set_banner("No accepted shot yet", "warn")
            p.info.setText("")
            self.win.view3d.clear_shot(key)
            return
        self._put_image(p, ev)
        p.set_state("accepted", self._accepted_caption(key, sid))
        p.info.setText(f"shot {ev.shot_id}")
        p.set_banner(None if ev.overlay_ok else "Flagged shot: no overlay (" + "; ".join(ev.reasons) + ")", "warn")
        if ev.frustum is not None:
            self.win.view3d.set_shot(key, ev.frustum, ev.display)     # it brings its own frame

    def _accepted_caption(self, key: str, sid: str) -> str:
        """"ACCEPTED AP · LEFT", or "· BOTH SIDES" for a view accepted for both (the AP and
        inlet are shared: the right side shows the left's shot, never labelled LEFT there)."""
        name = dict(SHOT_VIEWS)[key].upper()
        sides = [s for s, acc in self.state.accepted.items() if acc.get(key) == sid]
        where = "BOTH SIDES" if len(sides) > 1 else (self.state.side or "").upper()
        return f"ACCEPTED {name} · {where}".rstrip(" ·")

    @staticmethod
    def _put_image(panel, ev: ShotEvent):
        panel.set_image(ev.shown)
        panel.set_orientation(dict(ev.labels) if ev.labels else None)

    def on_preview(self, ev: PreviewFrameEvent):
        p = self.win.drr_panel
        n = self.cfg.drr.preview_px          # a coarse frame covers the full frame's field
        p.set_image(ev.shown if ev.shown is not None else ev.image, extent=(n, n))
        p.set_orientation(dict(ev.labels) if ev.labels else None)
        self.frames += 1
        if self.frames == 1:
            self.first_preview.emit()
        self._fps_n += 1
        now = time.perf_counter()
        if now - self._fps_t0 >= 1.0:
            self.fps, self._fps_n, self._fps_t0 = self._fps_n / (now - self._fps_t0), 0, now
        if ev.still != self._shown_still or now - self._last_readout >= 1 / READOUT_HZ:
            self._shown_still, self._last_readout = ev.still, now
            latency_ms = (self.stack.engine.clock() - ev.t_tracking) * 1e3
            set_text(p.info, f"{'AT REST · full quality' if ev.still else 'MOVING · coarse'} · "
                             f"{self.fps:4.1f} fps · render {ev.render_s * 1e3:.0f} ms")
            set_text(self.win.render_label, f"DRR {self.backend} {ev.render_s * 1e3:.0f} ms")
            set_text(self.win.latency_label,
                     f"latency {latency_ms:.0f} ms" if 0 <= latency_ms < 10_000 else "latency —")
        # the live frustum follows the C-arm once it rests: redrawing 3D during the hunt
        # would cost the GUI thread 50-150 ms a frame with software OpenGL
        if ev.still and ev.frustum is not None and now - self._last_3d > self.win.view3d.min_interval_s:
            self._last_3d = now
            self.win.view3d.set_live_frustum(ev.frustum)

    def on_preview_status(self, ev: PreviewStatusEvent):
        text = PREVIEW_BANNERS.get(ev.status)
        self.win.drr_panel.set_banner(text.format(reason=ev.reason) if text else None,
                                      "warn" if ev.status == "no_registration" else "error")

    def on_tracking(self, ev: TrackingEvent):
        self.markers = dict(ev.markers)
        dc = self.win.demo_controls
        now = time.perf_counter()
        if dc is not None and self.stack.sim is not None and now - self._last_joints_shown >= 1 / SLIDERS_HZ:
            j = self.stack.sim.carm_joints()          # moves from scripts or the autopilot show too
            if j != self._shown_joints:              # not five slider updates per tracking frame
                self._shown_joints, self._last_joints_shown = j, now
                dc.set_carm({k: getattr(j, k) for k in dc.carm()})
        for role, lab in self.win.marker_labels.items():
            m = self.markers.get(role)
            state = m.state if m else "lost"
            name = {"carm": "C-arm", "patient": "Patient", "tool": "Cannula"}[role]
            set_text(lab, f"<span style='color:{STATE_COLORS[state]}'>●</span> {name} {state}")
        c = ev.clock
        if c is not None and now - self._last_clock_readout >= 1 / READOUT_HZ:
            self._last_clock_readout = now
            set_text(self.win.clock_label, "tracker clock: its own times not sent" if c.offset_s is None else
                     f"tracker clock {c.offset_s:+.3f} s · jitter {c.jitter_s * 1e3:.1f} ms")

    def on_tool(self, ev: ToolPoseEvent):
        now = time.perf_counter()
        if ev.tip_pre is None:             # lost, stale or not registered: no cannula at an old pose
            if self._drawn_tool is not None:
                self._drawn_tool = None
                self.win.view3d.set_cannula(None, None)
            return
        if now - self._last_tool_3d > self.win.view3d.min_interval_s:
            last = self._drawn_tool
            moved = (last is None or np.linalg.norm(ev.tip_pre - last[0]) > CANNULA_REDRAW_MM
                     or np.degrees(np.arccos(np.clip(ev.axis_pre @ last[1], -1, 1))) > CANNULA_REDRAW_DEG)
            if moved:                      # tracker noise alone does not cost a 3D frame
                self._last_tool_3d = now
                self._drawn_tool = (np.array(ev.tip_pre), np.array(ev.axis_pre))
                self.win.view3d.set_cannula(ev.tip_pre, ev.axis_pre)

    def on_side_check(self, ev: SideCheckEvent):
        self.side_mismatch = ev.warning
        self.win.side_warning.say(ev.warning, "warn")

    def on_overlays(self, ev: OverlayEvent):
        """The live trajectory on the shots: painted at once, or — within 1/OVERLAY_HZ s of the
        last paint — the latest one when that interval ends (OverlayEvents come at tracker
        rate; each paint redraws up to four large shot panels)."""
        self.overlays = ev
        self.overlay_events += 1
        self._overlay_pacer.offer(ev)

    def _paint_overlays(self):
        ev = self.overlays
        colour = getattr(ev, "colour", None) if ev is not None else None
        panels = [(self.win.shot_panels[k], self.shown[k]) for k, _ in SHOT_VIEWS]
        panels.append((self.win.pending_panel, self.pending_shown))
        for panel, sid in panels:
            panel.set_overlay(ev.overlays.get(sid) if ev is not None and sid else None, colour=colour)
        if colour != self.verdict_colour:                 # the 3D trajectory in the verdict's colour too
            self.verdict_colour = colour
            self.win.view3d.set_trajectory_colour(colour)

    def on_registration(self, ev: RegistrationEvent):
        self.win.view3d.set_patient_marker(ev.T_pre_P)
        self.win.view3d.set_bone_visible(ev.known)
        if not ev.known:
            self.win.show_banner(UNREGISTERED, "warn")
        elif self.win.banner.text() == UNREGISTERED:
            self.win.show_banner(None)
        self.win.registration_label.setText(f"registration: {ev.method}" if ev.known else "registration: unknown")
        self.registered = ev.known
        self._show_register_button()

    def on_message(self, ev: MessageEvent):
        self.win.status_text.setText(ev.text)
        if ev.level == "error":
            self.win.show_banner(ev.text)

    def on_error(self, ev: ErrorEvent):
        self.win.show_banner(f"{ev.where}: {ev.message}")
        self.win.status_text.setText(f"error in {ev.where}: {ev.message}")
