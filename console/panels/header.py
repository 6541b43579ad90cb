"""The header the surgeon reads from two metres: the side, the step, what to do next, the counts.

Sizes follow shared/notes/or-console-ux.md: surgeon-facing text ≥ 12 mm cap height at 2 m
(≈ 42 px on a 24" 1080p panel, font ≈ 60 px) for the side and the step; the side coded by
text first and by the colour-blind-safe blue #0072B2 / orange #E69F00 second; the X-ray
count and the side's time (minutes and tenths) in a fixed place. ``set_scale`` follows the
window's height (1.0 at 1080 px). It paints a ``ProcedureState``; it decides nothing.
GUI thread only.
"""

from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QHBoxLayout, QLabel, QSizePolicy, QVBoxLayout, QWidget

from engine.workflow_model import VIEW_NAMES

SIDE_COLOURS = {"left": "#0072B2", "right": "#E69F00", None: "#3c444f"}
STEP_NAMES = {**VIEW_NAMES, "drill": "Drill", "verify": "Verify", "done": "Done"}


class StatusHeader(QWidget):
    """Side badge · step · prompt · counts. ``show_state(ProcedureState)``."""

    def __init__(self, parent=None):
        super().__init__(parent, objectName="status-header")
        lay = QHBoxLayout(self)
        lay.setContentsMargins(8, 4, 8, 4)
        lay.setSpacing(16)
        self.side = QLabel("NO SIDE", objectName="side-badge")
        self.side.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.step = QLabel("—", objectName="step-name")
        mid = QVBoxLayout()
        mid.setSpacing(0)
        self.prompt = QLabel("", objectName="prompt")
        self.prompt.setWordWrap(True)
        self.prompt.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        mid.addWidget(self.prompt)
        self.counts = QLabel("", objectName="counts")
        self.counts.setAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
        lay.addWidget(self.side)
        lay.addWidget(self.step)
        lay.addLayout(mid, 1)
        lay.addWidget(self.counts)
        self._scale = 1.0
        self._side = None
        self.set_scale(1.0)

    def set_scale(self, scale: float) -> None:
        self._scale = max(0.6, float(scale))
        self._style()

    def _px(self, px: float) -> int:
        return int(round(px * self._scale))

    def _style(self) -> None:
        key = (self._side, self._scale)
        if key == getattr(self, "_styled", None):
            return
        self._styled = key
        c = SIDE_COLOURS.get(self._side, SIDE_COLOURS[None])
        self.side.setStyleSheet(f"background: {c}; color: #ffffff; border-radius: {self._px(10)}px;"
                                f" padding: {self._px(4)}px {self._px(18)}px; font-size: {self._px(56)}px;"
                                " font-weight: 800;")
        self.step.setStyleSheet(f"font-size: {self._px(56)}px; font-weight: 800; color: #ffffff;")
        self.prompt.setStyleSheet(f"font-size: {self._px(30)}px; font-weight: 600; color: #ffd479;")
        self.counts.setStyleSheet(f"font-size: {self._px(28)}px; font-weight: 700; color: #e8eaed;")
        # the step's width fits the longest name: the prompt beside it never moves, never clips it
        for lab, texts in ((self.step, STEP_NAMES.values()), (self.side, ("RIGHT SIDE", "NO SIDE"))):
            lab.ensurePolished()
            fm = lab.fontMetrics()
            pad = 2 * self._px(18) + 8 if lab is self.side else 8
            lab.setMinimumWidth(max(fm.horizontalAdvance(t) for t in texts) + pad)

    def show_state(self, st) -> None:
        """Paint a ProcedureState (side, step, prompt, the side's X-rays and time)."""
        if st.side != self._side:
            self._side = st.side
            self._style()
        self.side.setText(f"{st.side.upper()} SIDE" if st.side else "NO SIDE")
        self.step.setText(STEP_NAMES.get(st.step, "—") if st.step else "—")
        self.prompt.setText(st.prompt)
        s = st.side_summary
        if s:
            minutes = s["total_time_s"] / 60.0
            self.counts.setText(f"X-rays {s['total_xrays']}  ·  {minutes:.1f} min")
        else:
            self.counts.setText("")
