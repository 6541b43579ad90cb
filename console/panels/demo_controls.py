"""Demo controls (simulated OR only): C-arm joints, cannula entry and angles, fault toggles.

Emits plain values; the main window forwards them to the simulated OR. GUI thread only.
Keys: arrow keys tilt (angular) and roll (orbital) the C-arm by 1° (Shift: 5°).
"""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import QCheckBox, QFormLayout, QGroupBox, QHBoxLayout, QLabel, QSlider, QVBoxLayout, QWidget

# joint -> (label, unit, min, max, default); limits of a Cios Fusion class mobile C-arm
CARM_JOINTS = {
    "orbital": ("Orbital (roll L/R)", "°", -95, 95, 0),
    "angular": ("Angular (tilt cran/caud)", "°", -60, 60, 0),
    "lift": ("Lift", "mm", 0, 450, 225),
    "wigwag": ("Wig-wag", "°", -10, 10, 0),
    "inout": ("In / out", "mm", 0, 200, 100),
}
TOOL_CONTROLS = {
    "lateral_deg": ("Cannula lateral angle", "°", -10, 60, 35),
    "caudal_deg": ("Cannula caudal angle", "°", -10, 50, 25),
    "entry_dx": ("Entry shift L/R", "mm", -30, 30, 0),
    "entry_dz": ("Entry shift cran/caud", "mm", -30, 30, 0),
    "depth": ("Advance", "mm", -60, 0, -40),
}


class _SliderRow(QWidget):
    def __init__(self, unit, lo, hi, value, on_change):
        super().__init__()
        lay = QHBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        self.slider = QSlider(Qt.Orientation.Horizontal)
        self.slider.setRange(lo, hi)
        self.slider.setValue(value)
        self.value_label = QLabel()
        self.value_label.setMinimumWidth(70)
        self.unit = unit
        lay.addWidget(self.slider, 1)
        lay.addWidget(self.value_label)
        self.slider.valueChanged.connect(lambda v: (self._show(v), on_change()))
        self._show(value)

    def _show(self, v):
        self.value_label.setText(f"{v} {self.unit}")


class DemoControls(QWidget):
    """``carm_changed(dict)``, ``tool_changed(dict)``, ``faults_changed(dict)``."""

    carm_changed = Signal(dict)
    tool_changed = Signal(dict)
    faults_changed = Signal(dict)

    def __init__(self, parent=None):
        super().__init__(parent)
        lay = QVBoxLayout(self)
        self.rows = {}
        for title, spec, signal in (("C-arm (simulated)", CARM_JOINTS, self._emit_carm),
                                    ("Cannula (simulated)", TOOL_CONTROLS, self._emit_tool)):
            box = QGroupBox(title)
            form = QFormLayout(box)
            form.setRowWrapPolicy(QFormLayout.RowWrapPolicy.WrapAllRows)   # a narrow dock: label above
            for key, (label, unit, lo, hi, val) in spec.items():
                row = _SliderRow(unit, lo, hi, val, signal)
                form.addRow(label, row)
                self.rows[key] = row
            lay.addWidget(box)
        faults = QGroupBox("Simulated faults")
        fl = QVBoxLayout(faults)
        self.fault_boxes = {}
        for key, text, on in (("noise", "Tracker noise", True), ("dropouts", "Marker dropouts", False),
                              ("calibration_error", "C-arm calibration error", True)):
            cb = QCheckBox(text)
            cb.setChecked(on)
            cb.toggled.connect(lambda _=False: self.faults_changed.emit(self.faults()))
            fl.addWidget(cb)
            self.fault_boxes[key] = cb
        lay.addWidget(faults)
        lay.addStretch(1)
        for key, joint, step in (("Up", "angular", 1), ("Down", "angular", -1),
                                 ("Left", "orbital", -1), ("Right", "orbital", 1)):
            QShortcut(QKeySequence(key), self, activated=lambda j=joint, s=step: self.nudge(j, s))
            QShortcut(QKeySequence(f"Shift+{key}"), self, activated=lambda j=joint, s=step: self.nudge(j, 5 * s))

    def nudge(self, key: str, delta: int):
        s = self.rows[key].slider
        s.setValue(s.value() + delta)

    def carm(self) -> dict:
        return {k: float(self.rows[k].slider.value()) for k in CARM_JOINTS}

    def tool(self) -> dict:
        return {k: float(self.rows[k].slider.value()) for k in TOOL_CONTROLS}

    def faults(self) -> dict:
        return {k: cb.isChecked() for k, cb in self.fault_boxes.items()}

    def set_carm(self, joints: dict):
        """Show joint values set elsewhere (autopilot, scripts) without re-emitting each."""
        for k, v in joints.items():
            if k in self.rows:
                s = self.rows[k].slider
                s.blockSignals(True)
                s.setValue(int(round(v)))
                s.blockSignals(False)
                self.rows[k]._show(s.value())

    def _emit_carm(self):
        self.carm_changed.emit(self.carm())

    def _emit_tool(self):
        self.tool_changed.emit(self.tool())
