"""The operator console's main window: layout only (panels, menus, status bar).

Top row: workflow bar · live DRR · pending shot · 3D view. Bottom row: the accepted AP,
Inlet and Teardrop shots with the live cannula trajectory. Demo controls dock on the right
(simulated OR only). What is shown and enabled is decided by :mod:`console.controller`
from engine events. GUI thread only.
"""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import (QDockWidget, QGridLayout, QHBoxLayout, QLabel, QMainWindow,
                               QProgressBar, QPushButton, QScrollArea, QVBoxLayout, QWidget)

from console.panels.banner import Banner
from console.panels.confirm_bar import ConfirmBar
from console.panels.demo_controls import DemoControls
from console.panels.image_panel import ImagePanel
from console.panels.view3d import PRESETS, View3D
from console.panels.workflow_bar import WorkflowBar
from engine.config import Config

TITLE = "X-GuideAR console — Research use only — not for clinical use"
SHOT_VIEWS = (("ap", "AP"), ("inlet", "Inlet"), ("teardrop", "Teardrop"))


class MainWindow(QMainWindow):
    """Holds the panels. ``ready`` fires once the CT is loaded (or failed to load)."""

    ready = Signal()
    open_ct_requested = Signal()
    open_session_requested = Signal()
    export_requested = Signal()

    def __init__(self, cfg: Config, demo: bool = True):
        super().__init__()
        self.cfg = cfg
        self.ct = None
        self.setWindowTitle(TITLE)
        central = QWidget(self)
        outer = QVBoxLayout(central)
        outer.setContentsMargins(4, 4, 4, 4)
        self.banner = Banner()
        outer.addWidget(self.banner)
        self.confirm_bar = ConfirmBar()
        outer.addWidget(self.confirm_bar)
        grid = QGridLayout()
        grid.setSpacing(4)
        self.workflow_bar = WorkflowBar()
        self.side_warning = Banner()
        self.side_warning.setProperty("level", "warn")
        left = QWidget()
        lv = QVBoxLayout(left)
        lv.setContentsMargins(0, 0, 0, 0)
        lv.addWidget(self.workflow_bar)
        lv.addWidget(self.side_warning)
        lv.addStretch(1)
        left.setFixedWidth(500)
        grid.addWidget(left, 0, 0, 2, 1)
        self.drr_panel = ImagePanel("Live DRR")
        self.pending_panel = ImagePanel("Pending shot")
        grid.addWidget(self.drr_panel, 0, 1)
        grid.addWidget(self.pending_panel, 0, 2)
        right3d = QWidget()
        r3 = QVBoxLayout(right3d)
        r3.setContentsMargins(0, 0, 0, 0)
        presets = QHBoxLayout()
        presets.addWidget(QLabel("3D", objectName="title"))
        self.preset_buttons = {}
        for name in PRESETS:
            b = QPushButton(name)
            b.setMinimumHeight(32)
            presets.addWidget(b)
            self.preset_buttons[name] = b
        r3.addLayout(presets)
        self.view3d = View3D()
        r3.addWidget(self.view3d, 1)
        for name, b in self.preset_buttons.items():
            b.clicked.connect(lambda _=False, n=name: self.view3d.set_preset(n))
        grid.addWidget(right3d, 0, 3)
        self.shot_panels = {}
        for col, (key, name) in enumerate(SHOT_VIEWS, start=1):
            p = ImagePanel(name)
            p.set_banner("No accepted shot yet", "warn")
            grid.addWidget(p, 1, col)
            self.shot_panels[key] = p
        for c in range(1, 4):
            grid.setColumnStretch(c, 1)
        grid.setRowStretch(0, 1)
        grid.setRowStretch(1, 1)
        outer.addLayout(grid, 1)
        self.setCentralWidget(central)
        self.demo_controls = None
        if demo:
            self.demo_controls = DemoControls()
            dock = QDockWidget("Demo controls (simulated OR)", self)
            scroll = QScrollArea()
            scroll.setWidget(self.demo_controls)
            scroll.setWidgetResizable(True)
            dock.setWidget(scroll)
            dock.setFeatures(QDockWidget.DockWidgetFeature.DockWidgetMovable)
            self.addDockWidget(Qt.DockWidgetArea.RightDockWidgetArea, dock)
        self._make_status_bar()
        self._make_menus()
        self.resize(1900, 1050)

    def _make_status_bar(self):
        sb = self.statusBar()
        self.marker_labels = {}
        for role, name in (("carm", "C-arm"), ("patient", "Patient"), ("tool", "Cannula")):
            lab = QLabel(f"{name}: —")
            sb.addWidget(lab)
            self.marker_labels[role] = lab
        self.render_label = QLabel("render —")
        self.latency_label = QLabel("latency —")
        self.backend_label = QLabel("backend —")
        self.clock_label = QLabel("")
        self.registration_label = QLabel("registration —")
        self.status_text = QLabel("Starting ...")
        for w in (self.render_label, self.latency_label, self.backend_label, self.clock_label,
                  self.registration_label):
            sb.addWidget(w)
        sb.addWidget(self.status_text, 1)
        self.progress = QProgressBar()
        self.progress.setRange(0, 100)
        self.progress.setMaximumWidth(220)
        sb.addPermanentWidget(self.progress)
        sb.addPermanentWidget(QLabel("RESEARCH USE ONLY"))

    def _make_menus(self):
        m = self.menuBar().addMenu("&File")
        for text, key, sig in (("Open CT…", "Ctrl+O", self.open_ct_requested),
                               ("Open / resume session…", "Ctrl+Shift+O", self.open_session_requested),
                               ("Export report…", "Ctrl+E", self.export_requested)):
            a = QAction(text, self)
            a.setShortcut(QKeySequence(key))
            a.triggered.connect(sig.emit)
            m.addAction(a)
        m.addSeparator()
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

    def on_ct_loaded(self, ct, poly):
        self.ct = ct
        self.view3d.set_bone_surface(poly)
        v = ct.volume
        self.status_text.setText(f"CT: {ct.label}  {v.shape[0]}×{v.shape[1]}×{v.shape[2]} voxels, "
                                 f"{'×'.join(f'{s:.2g}' for s in v.spacing)} mm")
        self.progress.hide()
        self.ready.emit()

    def on_ct_failed(self, message: str):
        self.show_banner(message)
        self.progress.hide()
        self.status_text.setText(message)
        self.ready.emit()
