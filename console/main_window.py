"""The operator console's main window: layout only (header, workflow column, stage, status).

Header: the side, the step, what to do next, the side's X-rays and time — large enough to
read at 2 m. Left column: the workflow bar (gloved-finger buttons), the side check, the
finished sides' summaries. Stage (``panels.stage``): the images being worked on large —
live DRR and pending shot while hunting, the three accepted views while drilling — the rest
and the 3D view as a strip. Demo controls dock on the right (simulated OR only). What is
shown and enabled is decided by the engine and painted by :mod:`console.controller`.
Sizes follow the window's height (``ui_scale``: 1.0 at 1080 px). GUI thread only.
"""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import (QDockWidget, QHBoxLayout, QLabel, QMainWindow, QProgressBar, QPushButton,
                               QGridLayout, QScrollArea, QSizePolicy, QVBoxLayout, QWidget)

from console.dialogs.xray_registration import XrayRegistrationDialog
from console.panels.banner import Banner
from console.panels.confirm_bar import ConfirmBar
from console.panels.demo_controls import DemoControls
from console.panels.guide_panels import AssessmentPanel, GuidancePanel
from console.panels.header import StatusHeader
from console.panels.image_panel import ImagePanel
from console.panels.stage import Stage
from console.panels.view3d import PRESETS, View3D
from console.panels.workflow_bar import WorkflowBar
from engine.config import Config

TITLE = "X-GuideAR console — Research use only — not for clinical use"
SHOT_VIEWS = (("ap", "AP"), ("inlet", "Inlet"), ("teardrop", "Teardrop"))
SHORTCUTS = ("Shift+L / Shift+R side · C capture · A accept · R reject · T retake · B back · N next · "
             "D start drilling · E drilling done · F full screen (Esc back) · ↑↓←→ C-arm (demo)")


class MainWindow(QMainWindow):
    """Holds the panels. ``ready`` fires once the CT is loaded (or failed to load)."""

    ready = Signal()
    open_ct_requested = Signal()
    open_session_requested = Signal()
    export_requested = Signal()
    register_xray_requested = Signal()
    setup_requested = Signal()            # File > Set-up…: the set-up wizards (console.dialogs.setup_wizard)
    plan_requested = Signal()             # File > Plan…: the planning dialog (console.dialogs.planning)

    def __init__(self, cfg: Config, demo: bool = True):
        super().__init__()
        self.cfg = cfg
        self.ct = None
        self.ui_scale = 1.0
        self.focus = "hunting"                 # the stage's focus (engine.procedure_prompt.focus)
        self._progress_text = self._ct_text = ""   # the status line's loading message, the CT's line
        self.setWindowTitle(TITLE)
        central = QWidget(self)
        outer = QVBoxLayout(central)
        outer.setContentsMargins(4, 4, 4, 4)
        outer.setSpacing(4)
        self.header = StatusHeader()
        outer.addWidget(self.header)
        self.banner = Banner()
        outer.addWidget(self.banner)
        self.confirm_bar = ConfirmBar()
        outer.addWidget(self.confirm_bar)
        body = QHBoxLayout()
        body.setSpacing(6)
        left = QWidget()
        lv = QVBoxLayout(left)
        lv.setContentsMargins(0, 0, 0, 0)
        self.workflow_bar = WorkflowBar()
        self.side_warning = Banner()
        self.side_warning.setProperty("level", "warn")
        self.summary = QLabel("", objectName="side-summary")
        self.summary.setWordWrap(True)
        self.summary.setTextFormat(Qt.TextFormat.RichText)
        self.summary.setAlignment(Qt.AlignmentFlag.AlignTop | Qt.AlignmentFlag.AlignLeft)
        lv.addWidget(self.workflow_bar)
        returns = QGridLayout()                # two by two: "↩ Teardrop" fits a 380-px column
        returns.setSpacing(4)
        self.return_buttons = {}
        for i, (key, name) in enumerate(SHOT_VIEWS + (("end", "Live"),)):
            b = QPushButton(f"↩ {name}" if key != "end" else "End return")
            b.setToolTip(f"Return the C-arm to the accepted {name} view (no exposure)" if key != "end"
                         else "Stop guiding back to a stored view")
            b.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Fixed)
            returns.addWidget(b, i // 2, i % 2)
            self.return_buttons[key] = b
        lv.addLayout(returns)
        self.register_button = QPushButton("Register from X-rays")
        self.register_button.setToolTip("2D/3D registration of the CT from the accepted AP and inlet shots "
                                        "(a window shows it; nothing is used until you accept)")
        self.register_button.clicked.connect(self.register_xray_requested.emit)
        self.register_button.setVisible(False)       # shown while it is the way on (the controller)
        lv.addWidget(self.register_button)
        self.xray_dialog = XrayRegistrationDialog(self)        # non-modal; opened by the button or menu
        self.guidance = GuidancePanel()
        self.assessment = AssessmentPanel()
        lv.addWidget(self.side_warning)
        lv.addWidget(self.guidance)
        lv.addWidget(self.assessment)
        lv.addWidget(self.summary, 1)
        self.left = QScrollArea()            # never taller than the screen: scrolls on a small one
        self.left.setWidget(left)
        self.left.setWidgetResizable(True)
        self.left.setFrameShape(QScrollArea.Shape.NoFrame)
        self.left.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        body.addWidget(self.left)
        self.drr_panel = ImagePanel("Live DRR")
        self.pending_panel = ImagePanel("Pending shot")
        self.shot_panels = {}
        for key, name in SHOT_VIEWS:
            p = ImagePanel(name)
            p.set_banner("No accepted shot yet", "warn")
            self.shot_panels[key] = p
        right3d = QWidget()
        r3 = QVBoxLayout(right3d)
        r3.setContentsMargins(0, 0, 0, 0)
        r3.setSpacing(2)
        presets = QHBoxLayout()
        presets.addWidget(QLabel("3D", objectName="title"))
        self.preset_buttons = {}
        for name in PRESETS:
            b = QPushButton(name)
            b.setMinimumHeight(32)
            b.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Fixed)
            presets.addWidget(b)
            self.preset_buttons[name] = b
        r3.addLayout(presets)
        self.view3d = View3D()
        r3.addWidget(self.view3d, 1)
        for name, b in self.preset_buttons.items():
            b.clicked.connect(lambda _=False, n=name: self.view3d.set_preset(n))
        self.stage = Stage({"drr": self.drr_panel, "pending": self.pending_panel, **self.shot_panels}, right3d)
        body.addWidget(self.stage, 1)
        outer.addLayout(body, 1)
        self.setCentralWidget(central)
        self.demo_controls = None
        self.demo_dock = None
        if demo:
            self.demo_controls = DemoControls()
            dock = QDockWidget("Demo controls (simulated OR)", self)
            scroll = QScrollArea()
            scroll.setWidget(self.demo_controls)
            scroll.setWidgetResizable(True)
            # its rows wrap (label above slider and value) rather than cut the values off
            scroll.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
            dock.setWidget(scroll)
            dock.setFeatures(QDockWidget.DockWidgetFeature.DockWidgetMovable
                             | QDockWidget.DockWidgetFeature.DockWidgetClosable)
            self.addDockWidget(Qt.DockWidgetArea.RightDockWidgetArea, dock)
            self.demo_dock = dock
        self._make_status_bar()
        self._make_menus()
        self.fit_screen()

    def fit_screen(self) -> None:
        """Fill the screen's available area (an OR workstation runs the console full size)."""
        from PySide6.QtGui import QGuiApplication

        screen = QGuiApplication.primaryScreen()
        geo = screen.availableGeometry() if screen is not None else None
        if geo is not None and geo.width() >= 800:
            self.setGeometry(geo)
        else:
            self.resize(1920, 1080)
        if self.demo_dock is not None and self.width() < 1500:
            self.demo_dock.hide()          # small screens: the images first (File > Demo controls)

    def resizeEvent(self, ev):
        super().resizeEvent(ev)
        scale = round(max(0.6, min(1.6, self.height() / 1080.0)), 2)
        if abs(scale - self.ui_scale) >= 0.05 or not hasattr(self, "_scaled"):
            self._scaled = True
            self.apply_scale(scale)

    def set_focus(self, focus: str) -> None:
        """The stage's focus ("hunting" | "views"), and the left column's room to match."""
        self.focus = focus
        self.stage.set_focus(focus)
        self._compact_steps()

    def _compact_steps(self) -> None:
        """The step list shows the current step only (the header names it too) on a short
        screen (1280 × 800), and while drilling or done: the guidance, the predicted screw and
        its verdict stay above the fold."""
        self.workflow_bar.set_compact_steps(self.ui_scale < 0.85 or self.focus == "views")

    def apply_scale(self, scale: float) -> None:
        """Type, buttons and columns for a window ``scale`` × a 1080-pixel-high one."""
        self.ui_scale = scale
        self.header.set_scale(scale)
        self.workflow_bar.set_scale(scale)
        self._compact_steps()
        for p in (self.drr_panel, self.pending_panel, *self.shot_panels.values()):
            p.set_scale(scale)
        self.left.setFixedWidth(int(round(380 * scale)) + 24)      # + the scroll bar: nothing clipped
        self.summary.setStyleSheet(f"font-size: {int(round(20 * scale))}px; color: #e8eaed;")
        self.guidance.set_scale(scale)
        self.assessment.set_scale(scale)
        for b in (*self.return_buttons.values(), self.register_button):
            px = max(40, int(round(52 * scale)))
            b.setMinimumHeight(px)               # and in the style sheet, whose min-height wins
            b.setStyleSheet(f"font-size: {max(12, int(round(17 * scale)))}px; padding: 2px; min-height: {px - 8}px;")
        if self.demo_dock is not None:
            self.demo_dock.setMaximumWidth(int(round(290 * max(scale, 0.8))))
        for b in self.preset_buttons.values():
            b.setStyleSheet(f"font-size: {max(11, int(round(16 * scale)))}px; padding: 2px 4px;")

    def _make_status_bar(self):
        sb = self.statusBar()
        self.marker_labels = {}
        for role, name in (("carm", "C-arm"), ("patient", "Patient"), ("tool", "Cannula")):
            lab = QLabel(f"{name}: —")
            sb.addWidget(lab)
            self.marker_labels[role] = lab
        self.render_label = QLabel("DRR —")              # the DRR backend and its last frame's time
        self.latency_label = QLabel("latency —")
        self.clock_label = QLabel("")
        self.registration_label = QLabel("registration —")
        self.status_text = QLabel("Starting ...")
        for w in (self.render_label, self.latency_label, self.clock_label, self.registration_label):
            sb.addWidget(w)
        # a narrow screen cuts the informative read-outs first, never the marker states, the
        # registration or the research-use label (at 1280 px these were pushed off the edge)
        for w in (self.render_label, self.latency_label, self.clock_label):
            w.setMinimumWidth(1)
        for w in self.marker_labels.values():
            w.setSizePolicy(QSizePolicy.Policy.Fixed, QSizePolicy.Policy.Preferred)
        self.registration_label.setSizePolicy(QSizePolicy.Policy.Fixed, QSizePolicy.Policy.Preferred)
        # the free message takes what is left (cut short, never squeezing the read-outs)
        self.status_text.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        sb.addWidget(self.status_text, 1)
        self.progress = QProgressBar()
        self.progress.setRange(0, 100)
        self.progress.setMaximumWidth(220)
        sb.addPermanentWidget(self.progress)
        self.research_label = QLabel("RESEARCH USE ONLY")
        self.research_label.setSizePolicy(QSizePolicy.Policy.Fixed, QSizePolicy.Policy.Preferred)
        sb.addPermanentWidget(self.research_label)

    def _make_menus(self):
        m = self.menuBar().addMenu("&File")
        for text, key, sig in (("Open CT…", "Ctrl+O", self.open_ct_requested),
                               ("Open / resume session…", "Ctrl+Shift+O", self.open_session_requested),
                               ("Export report…", "Ctrl+E", self.export_requested),
                               ("Plan…", "Ctrl+P", self.plan_requested),
                               ("Register from X-rays…", "Ctrl+R", self.register_xray_requested)):
            a = QAction(text, self)
            a.setShortcut(QKeySequence(key))
            a.triggered.connect(sig.emit)
            m.addAction(a)
        m.addSeparator()
        setup = QAction("Set-up: C-arm, cannula, registration…", self)
        setup.setShortcut(QKeySequence("Ctrl+Shift+S"))
        setup.triggered.connect(self.setup_requested.emit)
        m.addAction(setup)
        keys = QAction("Keyboard shortcuts", self)
        keys.triggered.connect(lambda: self.status_text.setText(SHORTCUTS))
        m.addAction(keys)
        if self.demo_dock is not None:
            m.addAction(self.demo_dock.toggleViewAction())
        q = QAction("Quit", self)
        q.setShortcut(QKeySequence("Ctrl+Q"))
        q.triggered.connect(self.close)
        m.addAction(q)

    def show_banner(self, text: str | None, level: str = "error"):
        self.banner.say(text, level)

    # slots for CTLoader (progress of CT loading and surface extraction)
    def on_progress(self, fraction: float, text: str):
        self.progress.show()
        self.progress.setValue(int(round(100 * fraction)))
        self.status_text.setText(text)
        self._progress_text = text

    def on_ct_loaded(self, ct):
        """The CT is read (its surface still being extracted: the progress bar stays)."""
        self.ct = ct
        v = ct.volume
        self._ct_text = (f"CT: {ct.label}  {v.shape[0]}×{v.shape[1]}×{v.shape[2]} voxels, "
                         f"{'×'.join(f'{s:.2g}' for s in v.spacing)} mm")
        self.status_text.setText(self._ct_text)

    def on_surface(self, poly):
        """The bone surface for the 3D view is ready."""
        self.view3d.set_bone_surface(poly)
        self.progress.hide()
        if self._progress_text and self.status_text.text() == self._progress_text:   # not "Extracting ..." for ever
            self.status_text.setText(self._ct_text)
        self.ready.emit()

    def on_ct_failed(self, message: str):
        self.show_banner(message)
        self.progress.hide()
        self.status_text.setText(message)
        self.ready.emit()
