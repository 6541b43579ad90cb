"""The set-up wizards: C-arm calibration, cannula pivot and spin, CT-to-patient registration.

A non-modal window (nothing waits on it): one tab per wizard, each painting its engine
wizard's state (``engine.calibration.wizards``) five times a second — what to do next, the
numbers while collecting, the fit's quality and a plot of its residuals — with buttons that
forward to the wizard. Accept puts the result in use (and the session journals it); until
then nothing changes. In the demo, "Demo: ..." buttons move the simulated OR the way a lab
assistant would (the calibration phantom onto the table, the cannula pivoting in its divot).
GUI thread only.
"""

from __future__ import annotations

import pyqtgraph as pg
from PySide6.QtCore import Qt, QTimer
from PySide6.QtWidgets import (QDialog, QHBoxLayout, QLabel, QPushButton, QTabWidget, QVBoxLayout,
                               QWidget)


def _fmt(v) -> str:
    if v is None or (isinstance(v, (list, tuple)) and not v):
        return "none"
    if isinstance(v, float):
        return f"{v:.3f}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


class _WizardTab(QWidget):
    """Message, numbers, a residual plot and buttons for one wizard."""

    def __init__(self, wizard, buttons: list[tuple[str, object]], plot_label: str, parent=None):
        super().__init__(parent)
        self.wizard = wizard
        lay = QVBoxLayout(self)
        self.message = QLabel("", objectName="wizard-message")
        self.message.setWordWrap(True)
        self.message.setStyleSheet("font-size: 20px; font-weight: 700; color: #ffd479;")
        lay.addWidget(self.message)
        self.numbers = QLabel("")
        self.numbers.setWordWrap(True)
        self.numbers.setTextFormat(Qt.TextFormat.RichText)
        self.numbers.setStyleSheet("font-size: 17px;")
        lay.addWidget(self.numbers)
        self.plot = pg.PlotWidget(background=(16, 18, 22))
        self.plot.setLabel("left", plot_label)
        self.plot.getAxis("left").enableAutoSIPrefix(False)       # mm stay mm (no "x0.001")
        self.plot.setMinimumHeight(160)
        self.bars = pg.BarGraphItem(x=[], height=[], width=0.6, brush=(86, 180, 233))
        self.plot.addItem(self.bars)
        lay.addWidget(self.plot, 1)
        row = QHBoxLayout()
        self.buttons = {}
        for text, slot in buttons:
            b = QPushButton(text)
            b.setMinimumHeight(56)
            b.clicked.connect(slot)
            row.addWidget(b)
            self.buttons[text] = b
        lay.addLayout(row)

    def refresh(self) -> None:
        st = self.wizard.state()
        self.message.setText(st.message)
        parts = [f"{k.replace('_', ' ')}: <b>{_fmt(v)}</b>" for k, v in st.progress.items()]
        if st.result:
            for k, v in st.result.items():
                if isinstance(v, dict):
                    parts.append(f"<b>{k}</b>: " + ", ".join(f"{a.replace('_', ' ')} {_fmt(b)}" for a, b in v.items()
                                                             if a != "residuals_mm"))
                else:
                    parts.append(f"{k.replace('_', ' ')}: <b>{_fmt(v)}</b>")
        for r in st.rows:
            if isinstance(r, dict) and r.get("reason"):
                parts.append(f"<span style='color:#E69F00'>{r.get('name', '')}: {r['reason']}</span>")
        if st.accepted:
            parts.append(f"<span style='color:#009E73'>in use; saved as {st.accepted}</span>")
        self.numbers.setText("<br>".join(parts))
        vals = [(i, name, float(v)) for i, (name, v) in enumerate(st.residuals.items()) if v is not None]
        self.bars.setOpts(x=[i for i, _, _ in vals], height=[v for _, _, v in vals], width=0.6)
        every = max(1, len(vals) // 12)           # one label per bar: the shot / pose / sphere's name
        self.plot.getAxis("bottom").setTicks([[(i, n) for k, (i, n, _) in enumerate(vals) if k % every == 0]])
        if "Accept" in self.buttons:
            self.buttons["Accept"].setEnabled(st.can_accept)
            self.buttons["Accept"].setToolTip("" if st.can_accept else st.why_not)


class SetupWizardDialog(QDialog):
    """Non-modal: ``show()`` it; it follows the stack it was made for until closed."""

    def __init__(self, stack, parent=None):
        from engine.calibration.wizards import DemoHand, make_wizards, setup_warnings

        super().__init__(parent)
        self.setWindowTitle("Set-up: C-arm, cannula, registration — Research use only")
        self.setModal(False)
        self.resize(900, 640)
        self.stack = stack
        demo = stack.sim is not None
        lay = QVBoxLayout(self)
        warn = setup_warnings(stack.cfg)
        self.warnings = QLabel("\n".join(warn))
        self.warnings.setWordWrap(True)
        self.warnings.setStyleSheet("background: #8a6a12; color: white; font-size: 17px; padding: 6px;")
        self.warnings.setVisible(bool(warn))
        lay.addWidget(self.warnings)
        self.tabs = QTabWidget()
        lay.addWidget(self.tabs, 1)
        self.carm, self.pivot, self.registration = make_wizards(stack)
        self.hand = DemoHand(stack.sim) if demo else None
        self._motion_timer = QTimer(self)
        self._motion_timer.timeout.connect(lambda: self.hand.step())
        tabs = []
        if self.carm is not None:
            b = [("Capture calibration X-ray", self.carm.capture), ("Redo", self.carm.redo), ("Accept", self._accept_carm)]
            if demo:
                b.insert(0, ("Demo: phantom on the table", lambda: stack.sim.place_calibration_phantom()))
            tabs.append(("C-arm", _WizardTab(self.carm, b, "RMS per shot (px)")))
        b = [("Collect pivot", lambda: self._collect("pivot")), ("Collect spin", lambda: self._collect("spin")),
             ("Collect check", lambda: self._collect("check")), ("Stop", lambda: self._collect(None)),
             ("Redo", self.pivot.redo), ("Accept", self._accept_pivot)]
        tabs.append(("Cannula", _WizardTab(self.pivot, b, "pivot residual (mm)")))
        b = [("Find the frame in the CT", self.registration.find), ("Accept", self._accept_registration)]
        tabs.append(("Registration", _WizardTab(self.registration, b, "residual per sphere (mm)")))
        for name, tab in tabs:
            self.tabs.addTab(tab, name)
        self.tab_widgets = dict(tabs)
        self._timer = QTimer(self)
        self._timer.timeout.connect(self.refresh)
        self._timer.start(200)
        self.refresh()

    def refresh(self) -> None:
        for tab in self.tab_widgets.values():
            tab.refresh()

    def _collect(self, phase):
        if self.hand is not None:                 # the demo's hand moves the cannula for that phase
            self.hand.start(phase)
        self.pivot.collect(phase)
        if self.hand is not None:
            if phase is None:
                self._motion_timer.stop()
            else:
                self._motion_timer.start(100)

    def _accept(self, fn, what: str):
        from engine.calibration import CalibrationError

        try:
            path = fn()
        except (CalibrationError, OSError, ValueError) as exc:
            self.tab_widgets[what].message.setText(f"Not accepted: {exc}")
            return
        self.tab_widgets[what].message.setText(f"In use; saved as {path}")

    def _accept_carm(self):
        self._accept(self.carm.accept, "C-arm")

    def _accept_pivot(self):
        self._accept(self.pivot.accept, "Cannula")

    def _accept_registration(self):
        self._accept(self.registration.accept, "Registration")

    def finish(self) -> None:
        """Stop listening to the stack (idempotent): the wizards unsubscribe and the demo's
        calibration phantom leaves the table (the patient back in the beam)."""
        if getattr(self, "_finished", False):
            return
        self._finished = True
        self._timer.stop()
        self._motion_timer.stop()
        for w in (self.carm, self.pivot, self.registration):
            if w is not None:
                w.close()
        if self.stack.sim is not None:
            self.stack.sim.place_calibration_phantom(False)

    def done(self, r):                          # closing the window
        self.finish()
        super().done(r)
