"""Starts the Qt application: theme, main window, CT loading, the engine stack; optional
screenshot-and-exit. Owns the lifecycle: open another CT, resume a session, export a report."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from engine.config import Config

RESOURCES = Path(__file__).resolve().parents[1] / "resources"


def make_app():
    import pyqtgraph as pg
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance() or QApplication(sys.argv[:1])
    app.setApplicationName("X-GuideAR console")
    app.setStyleSheet((RESOURCES / "style.qss").read_text(encoding="utf-8"))
    pg.setConfigOptions(imageAxisOrder="row-major", antialias=True)
    from console import gui_gc

    gui_gc.install(app)               # cycles are collected on this thread only (Qt objects in them)
    return app


class ConsoleApp:
    """The console's lifecycle on the GUI thread: CT → stack → controller, and back down."""

    def __init__(self, cfg: Config, session_folder=None, resume: bool = False, clock=None, ct=None):
        """``clock``: the stack's clock (default monotonic; the autopilot passes a simulated
        one); ``ct``: an already loaded CT (its bone surface is still extracted off-thread)."""
        import time

        from console.main_window import MainWindow

        self.cfg = cfg
        self.session_folder, self.resume = session_folder, resume
        self.clock = clock or time.monotonic
        self._preloaded = ct
        self.win = MainWindow(cfg, demo=cfg.tracking.source == "sim")
        self.stack = None
        self.controller = None
        self.loader = None
        self.win.open_ct_requested.connect(self.ask_open_ct)
        self.win.open_session_requested.connect(self.ask_resume)
        self.win.export_requested.connect(self.ask_export)
        self.win.setup_requested.connect(self.open_setup)
        self.setup_dialog = None

    def start(self):
        import threading

        from engine.drr.projector import warm_up

        self.splash = show_splash()
        self.win.show()
        self.splash.finish(self.win)
        from engine import thread_priority

        thread_priority.configure(self.cfg.threads.background_nice)   # before any worker starts
        self.win.view3d.start()                # its thread and llvmpipe's at the background level
        # the DRR kernels load while the CT is read: the first preview does not wait for them

        def warm():                       # its OpenMP team inherits the lowered priority
            thread_priority.background()
            warm_up(self.cfg.threads.numba)

        self._warm = threading.Thread(target=warm, name="drr-warm-up", daemon=True)
        self._warm.start()
        self.load_ct(self.cfg)

    def wait_until_running(self, timeout_s: float = 120.0) -> bool:
        """Process Qt events until the CT is loaded and the stack runs (scripts, benches);
        False when it did not within ``timeout_s`` (the window's banner says why)."""
        import time

        from PySide6.QtWidgets import QApplication

        deadline = time.monotonic() + timeout_s
        while self.controller is None and time.monotonic() < deadline:
            QApplication.processEvents()
            time.sleep(0.01)
        return self.controller is not None

    def load_ct(self, cfg: Config):
        from console.ct_loader import CTLoader

        self.cfg = cfg
        self.loader = CTLoader(cfg, ct=self._preloaded)
        self._preloaded = None
        self.loader.progress.connect(self.win.on_progress)
        self.loader.ct_ready.connect(self._on_loaded)
        self.loader.surface_ready.connect(self.win.on_surface)
        self.loader.surface_ready.connect(self._frozen)
        self.loader.failed.connect(self.win.on_ct_failed)
        self.loader.start()

    def _frozen(self, *_):
        """Everything of the start-up is alive now: it leaves the collector's generations."""
        from console import gui_gc

        if not getattr(self, "_gc_frozen", False):
            self._gc_frozen = True
            gui_gc.freeze()

    def _on_loaded(self, ct):
        """The CT is read: start the stack now (the preview comes); the 3D surface follows."""
        self.shutdown_stack()
        self.win.on_ct_loaded(ct)
        self._start_stack(ct)

    def reconfigure(self, cfg: Config) -> None:
        """Apply settings accepted while running (a calibration from a wizard): the stack
        restarts on ``cfg`` and the same session goes on (resumed; its registration too)."""
        if self.stack is None:
            self.cfg = cfg
            return
        folder, ct, truth = self.stack.session.folder, self.stack.ct, self.stack.sim_truth
        self.shutdown_stack()
        self.cfg = self.win.cfg = cfg
        self.session_folder, self.resume = folder, True
        self._start_stack(ct, truth)

    def _start_stack(self, ct, sim_truth=None):
        from console.controller import ConsoleController
        from engine.session import SessionError
        from engine.stack import build_stack

        try:
            # sim_truth: a restarted simulated OR keeps its truth (the C-arm's error, the table, ...)
            self.stack = build_stack(self.cfg, self.session_folder, ct=ct, resume=self.resume, clock=self.clock,
                                     sim_truth=sim_truth)
        except (SessionError, OSError, ValueError) as exc:
            self.win.show_banner(f"Session not started: {exc}")
            return
        self.controller = ConsoleController(self.win, self.stack)
        if self.loader is not None:
            self.controller.first_preview.connect(self.loader.go_on.set)   # then the 3D surface
        self.stack.start()
        self.win.status_text.setText(f"Session: {self.stack.session.folder}")
        from engine.calibration.wizards import setup_warnings

        warn = setup_warnings(self.cfg)
        if warn:                                  # an old or foreign calibration: said at start
            self.win.show_banner("; ".join(warn) + " (File > Set-up)", "warn")

    def open_setup(self):
        """The set-up wizards in a window of their own (non-modal: the console goes on)."""
        from console.dialogs.setup_wizard import SetupWizardDialog

        if self.stack is None:
            self.win.show_banner("Set-up needs a loaded CT and a running session", "warn")
            return
        if self.setup_dialog is not None:
            self.setup_dialog.done(0)
        self.setup_dialog = SetupWizardDialog(self.stack, self.win)
        self.setup_dialog.show()
        return self.setup_dialog

    def shutdown_stack(self):
        if getattr(self, "setup_dialog", None) is not None:   # its wizards listen to this stack
            self.setup_dialog.done(0)
            self.setup_dialog = None
        if self.controller is not None:
            self.controller.detach()
            self.controller = None
        if self.stack is not None:
            self.stack.stop()
            self.stack = None

    def shutdown(self):
        if self.loader is not None:
            self.loader.go_on.set()
            self.loader.wait(30_000)
        warm = getattr(self, "_warm", None)
        if warm is not None:
            warm.join(30.0)
        self.shutdown_stack()

    # -- menu actions ---------------------------------------------------------------------
    def ask_open_ct(self):
        from PySide6.QtWidgets import QFileDialog

        path, _ = QFileDialog.getOpenFileName(self.win, "Open CT", str(Path.home()),
                                              "CT volumes (*.nii *.nii.gz *.nrrd *.nhdr);;All files (*)")
        if not path:
            path = QFileDialog.getExistingDirectory(self.win, "…or a DICOM series folder", str(Path.home()))
        if path:
            self.session_folder, self.resume = None, False
            self.load_ct(dataclasses.replace(self.cfg, ct=dataclasses.replace(self.cfg.ct, path=str(path))))

    def ask_resume(self):
        from PySide6.QtWidgets import QFileDialog

        path = QFileDialog.getExistingDirectory(self.win, "Open / resume session",
                                                str(self.cfg.resolve(self.cfg.session.folder)))
        if path:
            self.session_folder, self.resume = path, True
            self.load_ct(self.cfg)

    def ask_export(self):
        from PySide6.QtWidgets import QFileDialog

        if self.stack is None:
            return
        path = QFileDialog.getExistingDirectory(self.win, "Export report to", str(self.stack.session.folder))
        if path:
            self.stack.procedure.do("export_report", path)


def show_splash():
    """The start-up splash, carrying the research-use notice (DESIGN.md, Safety)."""
    from PySide6.QtCore import Qt
    from PySide6.QtGui import QColor, QFont, QPainter, QPixmap
    from PySide6.QtWidgets import QApplication, QSplashScreen

    pm = QPixmap(720, 300)
    pm.fill(QColor("#121417"))
    p = QPainter(pm)
    p.setPen(QColor("#e8eaed"))
    p.setFont(QFont("Sans", 30, QFont.Weight.Bold))
    p.drawText(pm.rect().adjusted(0, -60, 0, 0), Qt.AlignmentFlag.AlignCenter, "X-GuideAR console")
    p.setPen(QColor("#ffb347"))
    p.setFont(QFont("Sans", 18, QFont.Weight.Bold))
    p.drawText(pm.rect().adjusted(0, 60, 0, 0), Qt.AlignmentFlag.AlignCenter,
               "Research use only — not for clinical use")
    p.end()
    splash = QSplashScreen(pm)
    splash.show()
    QApplication.processEvents()
    return splash


def quit_on_signals(app, on_signal=None):
    """SIGTERM and SIGINT end the console as closing its window does: ``on_signal(name)``
    (default: quit the Qt loop), so the caller's shutdown stops the stack and the session
    journals ``closed``. Python runs a signal handler only when it gets the GIL back from Qt;
    a 200 ms timer gives it that chance while the loop waits. Returns the timer (keep it)."""
    import signal

    from PySide6.QtCore import QTimer

    act = on_signal or (lambda name: app.quit())
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, lambda signum, _frame: act(signal.Signals(signum).name))
    timer = QTimer(app)
    timer.timeout.connect(lambda: None)
    timer.start(200)
    return timer


def run_console(cfg: Config, screenshot: str | None = None) -> int:
    """Open the console; with ``screenshot``, save a composed screenshot once the CT shows
    and the first preview arrived (or after 90 s), then exit."""
    from PySide6.QtCore import QTimer

    from console.screenshot import save_screenshot

    app = make_app()
    capp = ConsoleApp(cfg)
    if screenshot:
        def shoot():
            save_screenshot(capp.win, screenshot, [capp.win.view3d])
            capp.win.close()

        def when_ready():
            c = capp.controller
            waited = getattr(when_ready, "n", 0)
            when_ready.n = waited + 1
            # the first run on a machine compiles the DRR kernels (~30 s): wait up to 90 s for a
            # preview rather than shoot a black panel
            if (c is not None and c.frames > 0) or waited > 900 or capp.stack is None:
                QTimer.singleShot(300, shoot)
            else:
                QTimer.singleShot(100, when_ready)
        capp.win.ready.connect(lambda: QTimer.singleShot(100, when_ready))
    capp.start()
    _timer = quit_on_signals(app)    # noqa: F841 - alive while the loop runs
    rc = app.exec()
    try:
        capp.shutdown()
    finally:
        capp.win.view3d.close_vtk()
    return rc
