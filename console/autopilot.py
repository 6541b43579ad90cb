"""``python main.py autopilot --out DIR``: the headless autopilot's procedure, run in the real
console by clicking its buttons (QTest), with a screenshot after every press.

The procedure script (``engine.autopilot.script``) is the same as ``--headless``; only the
operator differs: :class:`ConsoleOperator` presses the workflow bar's buttons (and the side
switch) instead of calling the procedure, and waits until the console shows the new state.
Time is the same simulated clock; after every clock step Qt events are processed so the
panels update. Screenshots (``DIR/screenshots/NN-<side>-<step>-<action>.png``) are whole
window grabs composed with the VTK view's pixels, and while the "Register from X-rays"
dialog is open, a grab of it too (``NN-...-<action>-xray-registration.png``). Without a
display it re-runs itself under ``xvfb-run``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from engine.autopilot.headless import XRAY_REGISTRATION_WAIT_S, HeadlessOperator, ManualClock
from engine.autopilot.operator import AutopilotError

BUTTON_ACTIONS = ("capture", "accept", "reject", "retake", "back", "next", "start_drilling", "drilling_done")
XRAY_DIALOG_BUTTONS = {"accept_xray_registration": "accept", "reject_xray_registration": "reject",
                       "cancel_xray_registration": "cancel"}


class ConsoleOperator(HeadlessOperator):
    """The Operator on the console: ``act`` clicks; ``elapse`` also lets the GUI draw."""

    def __init__(self, capp, clock: ManualClock, shots_dir: Path, app, signalled: list | None = None):
        super().__init__(capp.stack, clock)
        self.capp, self.app, self.shots_dir = capp, app, shots_dir
        self.n = 0
        self.screenshots: list[str] = []
        self.signalled = [] if signalled is None else signalled   # SIGTERM / SIGINT names: stop cleanly

    def _pump(self, ms: int = 5):
        """Process Qt events for ``ms`` milliseconds, sleeping in between without the GIL:
        ``QTest.qWait`` holds it while it waits, which starved the worker threads (the
        registration from X-rays took 66 s instead of 3.5 s; measured, shared 2 cores)."""
        from PySide6.QtCore import QEvent
        from PySide6.QtWidgets import QApplication

        end = time.monotonic() + ms / 1000.0
        while True:
            QApplication.processEvents()
            QApplication.sendPostedEvents(None, QEvent.Type.DeferredDelete)
            left = end - time.monotonic()
            if left <= 0:
                break
            time.sleep(min(0.005, left))
        if self.signalled:
            raise AutopilotError(f"stopped by {self.signalled[0]}")

    def _widget_for(self, action: str, arg):
        bar = self.capp.win.workflow_bar
        if action in BUTTON_ACTIONS and arg is None:
            return bar.buttons[action]
        if action == "select_side":
            return bar.side_buttons[arg]
        if action == "register_xray":                # opens the dialog and starts the run (hidden: the menu's)
            b = self.capp.win.register_button
            return b if b.isVisible() else None
        if action in XRAY_DIALOG_BUTTONS:
            return self.capp.win.xray_dialog.buttons[XRAY_DIALOG_BUTTONS[action]]
        if action == "confirm":                      # the question's answer button, in the window
            self._pump(30)
            return self.capp.win.confirm_bar.buttons.get(arg)
        return None

    def act(self, action: str, arg=None):
        from PySide6.QtCore import Qt
        from PySide6.QtTest import QTest

        ctl = self.capp.controller
        w = self._widget_for(action, arg)
        if w is None and action == "confirm":
            raise AutopilotError(f"the question's answer {arg!r} is not on screen")
        if w is None:          # no button for it (e.g. the verification view): the menu's route
            st = super().act(action, arg)
        else:
            if not w.isEnabled():
                raise AutopilotError(f"{action}: the button is disabled ({w.toolTip() or 'not allowed'})")
            QTest.mouseClick(w, Qt.MouseButton.LeftButton)
            if not self.stack.procedure.wait_until_idle(self.wait_s):
                raise AutopilotError(f"the console did not handle {action!r} within {self.wait_s:g} s")
            st = self.stack.procedure.state()
        deadline = time.monotonic() + self.wait_s
        while (ctl.state is None or ctl.state.t < st.t) and time.monotonic() < deadline:   # the GUI shows it (or newer)
            self._pump()
        self._pump(60)
        self.screenshot(action, arg)
        return st

    def elapse(self, seconds: float) -> None:
        left = float(seconds)
        while left > 1e-9:
            dt = min(self.step_s, left)
            super().elapse(dt)
            left -= dt
            self._pump(2)

    def pause_real(self, seconds: float) -> None:
        self._pump(max(1, int(round(seconds * 1000))))

    def wait_xray_registration(self, timeout_s: float = XRAY_REGISTRATION_WAIT_S):
        """The headless wait, then until the dialog shows that result (its screenshot must)."""
        ev = super().wait_xray_registration(timeout_s)
        dialog = self.capp.win.xray_dialog
        deadline = time.monotonic() + self.wait_s
        while (dialog.run, dialog.run_status) != (ev.run, ev.status) and time.monotonic() < deadline:
            self._pump()
        self._pump(60)
        return ev

    def screenshot(self, action: str, arg=None) -> None:
        from console.screenshot import save_screenshot

        st = self.capp.controller.state
        self.n += 1
        name = f"{self.n:02d}-{(st.side or 'none')}-{st.step or 'start'}-{action}{'-' + arg if arg else ''}.png"
        save_screenshot(self.capp.win, self.shots_dir / name, [self.capp.win.view3d])
        self.screenshots.append(name)
        dialog = self.capp.win.xray_dialog
        if dialog.isVisible():
            extra = name.replace(".png", "-xray-registration.png")
            dialog.grab().save(str(self.shots_dir / extra))
            self.screenshots.append(extra)


def _ensure_display() -> int | None:
    """Re-run under xvfb-run when there is no display; returns its exit code, or None to go on."""
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or os.environ.get("XG_NO_REEXEC"):
        return None
    if shutil.which("xvfb-run") is None:
        sys.stderr.write("error: no display and no xvfb-run: install xvfb or use --headless\n")
        return 2
    env = {**os.environ, "XG_NO_REEXEC": "1"}
    return subprocess.call(["xvfb-run", "-a", "-s", "-screen 0 1920x1080x24", sys.executable] + sys.argv, env=env)


def run_console_autopilot(args) -> int:
    """The CLI entry (``main.py autopilot`` without ``--headless``)."""
    from engine.autopilot.runner import AutopilotSetupError, finish, prepare, run_script
    from engine.cli import UsageError
    from engine.cli.autopilot_cmd import parse_sides
    from engine.report import format_text

    sides = parse_sides(args.sides)
    rc = _ensure_display()
    if rc is not None:
        return rc
    cfg = args.cfg
    try:
        ct, out, session_dir = prepare(cfg, args.out, sides)
    except AutopilotSetupError as exc:
        raise UsageError(str(exc)) from None
    from console.app import ConsoleApp, make_app, quit_on_signals

    t0 = time.perf_counter()
    app = make_app()
    clock = ManualClock()
    capp = ConsoleApp(cfg, session_folder=session_dir, clock=clock, ct=ct)
    signalled: list[str] = []
    _timer = quit_on_signals(app, signalled.append)   # noqa: F841 - the script stops at its next step
    capp.win.fit_screen()
    capp.start()
    if not capp.wait_until_running():
        raise UsageError("the console did not start (see its banner)")
    shots_dir = out / "screenshots"
    shots_dir.mkdir(parents=True, exist_ok=True)
    op = ConsoleOperator(capp, clock, shots_dir, app, signalled)
    from PySide6.QtGui import QCursor

    QCursor.setPos(capp.win.mapToGlobal(capp.win.rect().bottomLeft()))   # the pointer off the images
    try:
        try:
            op.elapse(1.0)
            op.screenshot("start")
            error, log = run_script(op, capp.stack.plans.as_dicts(), sides, args.seed)   # the plans in use
        except AutopilotError as exc:          # a signal before the script began
            error, log = exc.reason, []
        op.screenshot("end")
    finally:
        op.close()
        capp.win.close()
        app.processEvents()
        capp.shutdown()
        capp.win.view3d.close_vtk()
    result = finish(cfg, out, session_dir, sides, args.seed, error, log, clock(), time.perf_counter() - t0,
                    screenshots=op.screenshots)
    if getattr(args, "json", False):          # as the headless autopilot: summary + report
        json.dump({**result.summary, "report": result.report}, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(format_text(result.report))
        sys.stdout.write(f"\n{len(op.screenshots)} screenshots in {shots_dir}\n")
    if error:
        sys.stderr.write(f"error: the simulated procedure stopped: {error} (session kept in {session_dir})\n")
        return 1
    return 0
