"""The planning dialog (non-modal): each side's S2AI plan, loaded, picked or computed.

Per side: the plan's numbers (entry, target, lateral and caudal angles, length, clearance,
the 60 / 90 mm safe diameters, where it came from); two reformatted slices through the plan
(``engine.plan_slices``: the engine sends the images, their edge labels and the plan's marks
in pixels) on which a click sets the entry or the target (the clicked pixel goes back to the
engine, which maps it to the CT); load a Slicer ``.mrk.json`` (a path field, or a non-native
file dialog opened with ``open()``: nothing blocks); the automatic plan with its progress;
export of the plans and achieved trajectories (default: the session folder). Every number
is the engine's; the dialog emits procedure actions (``action(name, arg)``). GUI thread.
"""

from __future__ import annotations

import pyqtgraph as pg
from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (QButtonGroup, QDialog, QFileDialog, QGridLayout, QHBoxLayout, QLabel, QLineEdit,
                               QProgressBar, QPushButton, QRadioButton, QVBoxLayout)

from console.panels.image_panel import ImagePanel

MARK_STYLE = {"entry": ((255, 220, 0), "o", 14), "target": ((255, 80, 220), "d", 14),
              "60": ((80, 255, 120), "s", 11), "90": ((255, 90, 90), "s", 11)}
SOURCES = {"ct": "the CT's plans file", "phantom": "the phantom's design", "file": "a Slicer file",
           "picked": "picked on the slices", "auto": "the automatic plan", "script": "a script"}


def _xyz(p) -> str:
    return ", ".join(f"{v:.1f}" for v in p)


def plan_html(ev) -> str:
    """A PlanEvent's numbers, as printed in the dialog."""
    if ev is None or not ev.known:
        return f"<b>No plan</b>{' — ' + ev.reason if ev is not None and ev.reason else ''}"
    resumed = " (resumed)" if ev.details and ev.details.get("resumed") else ""
    where = SOURCES.get(ev.source, ev.source)
    rows = [f"<b>{ev.side.upper()} plan</b> · from {where}{resumed} · version {ev.version}",
            f"entry <b>{_xyz(ev.entry)}</b> mm &nbsp; target <b>{_xyz(ev.target)}</b> mm (CT, LPS)",
            f"lateral <b>{ev.lateral_deg:.1f}°</b> · caudal <b>{ev.caudal_deg:.1f}°</b> · "
            f"length <b>{ev.length_mm:.1f} mm</b>"]
    clear = "not assessed" if ev.clearance_mm is None else f"{ev.clearance_mm:.1f} mm"
    diam = ("Ø max " + " · ".join(f"{k} mm screw <b>{v:.1f} mm</b>" for k, v in
                                  sorted(ev.diameters_mm.items(), key=lambda kv: float(kv[0])))
            if ev.diameters_mm else "safe diameters: distance map not built yet")
    rows.append(f"clearance <b>{clear}</b> · {diam}")
    return "<br>".join(rows)


class SlicePanel(ImagePanel):
    """A reformatted slice with the plan's marks; a left click emits the pixel (u, v)."""

    clicked = Signal(str, float, float)          # slice name, u, v

    def __init__(self, title: str, parent=None):
        super().__init__(title, parent)
        self.slice = None
        self.line = pg.PlotDataItem(pen=pg.mkPen((0, 230, 255), width=2))
        self.line.setZValue(10)
        self.vb.addItem(self.line)
        self.marks = {}
        for z, (name, (rgb, symbol, size)) in enumerate(MARK_STYLE.items()):
            it = pg.ScatterPlotItem(size=size, symbol=symbol, pen=pg.mkPen("k", width=1), brush=pg.mkBrush(rgb))
            it.setZValue(11 + z)
            self.vb.addItem(it)
            self.marks[name] = it
        self.glw.scene().sigMouseClicked.connect(self._click)

    def show_slice(self, sl) -> None:
        self.slice = sl
        self.set_image(sl.image)
        self.set_orientation(dict(sl.labels))
        self.set_state("accepted", sl.title)
        m = sl.marks
        self.line.setData([m["entry"][0], m["target"][0]], [m["entry"][1], m["target"][1]])
        for name, it in self.marks.items():
            it.setData([m[name][0]], [m[name][1]])

    def _click(self, ev) -> None:
        if self.slice is None or ev.button() != Qt.MouseButton.LeftButton or ev.double():
            return
        p = self.vb.mapSceneToView(ev.scenePos())
        h, w = self.slice.image.shape
        if -0.5 <= p.x() <= w - 0.5 and -0.5 <= p.y() <= h - 0.5:
            self.clicked.emit(self.slice.name, float(p.x()), float(p.y()))


class PlanningDialog(QDialog):
    """Paint with ``show_plan`` / ``show_slices`` / ``show_progress`` / ``show_export``;
    operator requests leave as ``action(name, arg)`` (``Procedure.do``)."""

    action = Signal(str, object)

    def __init__(self, parent=None, session_folder: str = ""):
        super().__init__(parent)
        self.setWindowTitle("S2AI planning — Research use only")
        self.setModal(False)
        self.side = "left"
        self.plans, self.slices = {}, {}
        lay = QVBoxLayout(self)
        top = QHBoxLayout()
        self.side_buttons = {}
        group = QButtonGroup(self)
        for side in ("left", "right"):
            b = QPushButton(f"{side.upper()} SIDE", objectName=f"side-{side}", checkable=True)
            b.clicked.connect(lambda _=False, s=side: self.set_side(s))
            group.addButton(b)
            top.addWidget(b)
            self.side_buttons[side] = b
        self.side_buttons["left"].setChecked(True)
        top.addWidget(QLabel("Click sets:"))
        self.point_buttons = {p: QRadioButton(p.capitalize()) for p in ("entry", "target")}
        self.point_buttons["entry"].setChecked(True)
        for b in self.point_buttons.values():
            top.addWidget(b)
        top.addStretch(1)
        lay.addLayout(top)
        self.numbers = QLabel("", objectName="side-summary", textFormat=Qt.TextFormat.RichText, wordWrap=True)
        lay.addWidget(self.numbers)
        images = QHBoxLayout()
        self.panels = {name: SlicePanel(name) for name in ("axial-oblique", "sagittal-oblique")}
        for p in self.panels.values():
            p.setMinimumSize(360, 360)
            p.clicked.connect(self._picked)
            images.addWidget(p, 1)
        lay.addLayout(images, 1)
        grid = QGridLayout()
        self.path = QLineEdit(placeholderText="a 3D Slicer line: PLAN.mrk.json")
        self.browse_plan = QPushButton("Browse…")
        self.load = QPushButton("Load plan")
        self.auto = QPushButton("Automatic plan")
        self.progress = QProgressBar()
        self.progress.setRange(0, 100)
        self.folder = QLineEdit(placeholderText=f"the session folder {session_folder}".strip())
        self.browse_folder = QPushButton("Browse…")
        self.export = QPushButton("Export plans and trajectories")
        for r, row in enumerate(((self.path, self.browse_plan, self.load), (self.progress, None, self.auto),
                                 (self.folder, self.browse_folder, self.export))):
            for c, w in enumerate(row):
                if w is not None:
                    grid.addWidget(w, r, c)
        lay.addLayout(grid)
        self.status = QLabel("", wordWrap=True)
        lay.addWidget(self.status)
        self.browse_plan.clicked.connect(lambda: self._browse("plan"))
        self.browse_folder.clicked.connect(lambda: self._browse("folder"))
        self.load.clicked.connect(lambda: self.path.text().strip() and self.action.emit(
            "plan_load", {"side": self.side, "path": self.path.text().strip()}))
        self.auto.clicked.connect(self._auto)
        self.export.clicked.connect(lambda: self.action.emit("export_plans", self.folder.text().strip() or None))
        self.resize(1000, 820)

    # -- operator -------------------------------------------------------------------------
    def set_side(self, side: str) -> None:
        self.side = side
        self.side_buttons[side].setChecked(True)
        self.action.emit("plan_slices", {"side": side})       # the engine sends its slices
        self._paint()

    def point(self) -> str:
        return "entry" if self.point_buttons["entry"].isChecked() else "target"

    def _picked(self, name: str, u: float, v: float) -> None:
        ev = self.slices.get(self.side)
        if ev is not None:
            self.action.emit("plan_pick", {"side": self.side, "point": self.point(), "slice": name, "u": u, "v": v,
                                           "slices_id": ev.slices_id})

    def _auto(self) -> None:
        self.auto.setEnabled(False)
        self.progress.setValue(0)
        self.action.emit("plan_auto", self.side)

    def _browse(self, what: str) -> None:
        """A non-native, non-modal file dialog (shown, not exec'd): the console and scripts
        keep running while it is open; choosing a file calls back."""
        dlg = QFileDialog(self, "Load a 3D Slicer plan" if what == "plan" else "Export to folder")
        dlg.setOption(QFileDialog.Option.DontUseNativeDialog, True)
        if what == "plan":
            dlg.setFileMode(QFileDialog.FileMode.ExistingFile)
            dlg.setNameFilters(["Slicer markups (*.mrk.json *.json)", "All files (*)"])
            dlg.fileSelected.connect(lambda p: (self.path.setText(p), self.load.click()))
        else:
            dlg.setFileMode(QFileDialog.FileMode.Directory)
            dlg.fileSelected.connect(self.folder.setText)
        dlg.setWindowModality(Qt.WindowModality.NonModal)
        self.file_dialog = dlg
        dlg.show()

    # -- engine events --------------------------------------------------------------------
    def show_plan(self, ev) -> None:
        self.plans[ev.side] = ev
        self._paint()

    def show_slices(self, ev) -> None:
        self.slices[ev.side] = ev
        self._paint()

    def show_progress(self, ev) -> None:
        self.status.setText(f"{ev.side.upper()}: {ev.text}" if ev.side else ev.text)
        self.status.setStyleSheet("" if ev.ok else "color: #ff8a65; font-weight: 700;")
        if ev.task == "auto":
            self.progress.setValue(int(round(100 * ev.fraction)))
            if ev.done:
                self.auto.setEnabled(True)

    def show_export(self, ev) -> None:
        self.status.setText(f"export failed: {ev.error}" if ev.error else
                            f"{len(ev.paths)} files written to {ev.folder}: " +
                            ", ".join(p.rsplit("/", 1)[-1] for p in ev.paths))

    def _paint(self) -> None:
        other = "right" if self.side == "left" else "left"
        o = self.plans.get(other)
        brief = (f"<br><span style='color:#9aa0a6'>{other.upper()}: "
                 + (f"lateral {o.lateral_deg:.1f}°, caudal {o.caudal_deg:.1f}°, "
                    f"from {SOURCES.get(o.source, o.source)}" if o is not None and o.known else "no plan") + "</span>")
        self.numbers.setText(plan_html(self.plans.get(self.side)) + brief)
        ev = self.slices.get(self.side)
        for p in self.panels.values():
            sl = next((s for s in ev.slices if s.name == p.name), None) if ev is not None else None
            if sl is not None:
                p.show_slice(sl)
                p.set_banner("No plan yet: the first click makes one (default S2AI angles)"
                             if ev.provisional else None, "warn")
