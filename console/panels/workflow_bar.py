"""The workflow bar: side selector, the steps with their shot counts, the big action buttons.

It decides nothing: ``update_state`` takes what the engine's state machine allows (and why
not) and enables buttons from it; clicks are forwarded as ``action(name)``. GUI thread only.
"""

from __future__ import annotations

from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import (QButtonGroup, QGridLayout, QHBoxLayout, QLabel, QPushButton,
                               QVBoxLayout, QWidget)

STEPS = (("ap", "AP"), ("inlet", "Inlet"), ("teardrop", "Teardrop"), ("drill", "Drill"), ("verify", "Verify"))

# action name -> (button text, key, object name for styling)
ACTIONS = {
    "capture": ("Capture", "C", "capture"),
    "accept": ("Accept", "A", "accept"),
    "reject": ("Reject", "R", "reject"),
    "retake": ("Retake", "T", ""),
    "back": ("Back", "B", ""),
    "next": ("Next", "N", ""),
    "start_drilling": ("Start drill", "D", ""),
    "drilling_done": ("Drill done", "E", ""),
}

_STEP_STYLE = ("QLabel {{ border-radius: 8px; padding: {pad}px 10px; font-size: {font}px; font-weight: 700;"
               " background: {bg}; color: {fg}; border: 2px solid {border}; }}")
# a gloved finger on a touch screen: ≥ 20 mm ≈ 72 px on a 24" 1080p panel (or-console-ux.md)
BUTTON_PX = 72
REASON_S = 8.0              # a refused key's reason stays this long under the buttons


class WorkflowBar(QWidget):
    """Emits ``action(name)`` for buttons and keys, ``side_selected(side)`` for the side switch."""

    action = Signal(str)
    side_selected = Signal(str)

    def __init__(self, parent=None):
        super().__init__(parent)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(6, 6, 6, 6)
        sides = QHBoxLayout()
        self.side_group = QButtonGroup(self)
        self.side_buttons = {}
        for side, key in (("left", "Shift+L"), ("right", "Shift+R")):
            b = QPushButton(f"{side.upper()}  [\u21e7{key[-1]}]")   # ⇧R: a bare R is Reject
            b.setToolTip(f"{side} side [{key}]")
            b.setCheckable(True)
            b.setObjectName(f"side-{side}")
            self.side_group.addButton(b)
            b.clicked.connect(lambda _=False, s=side: self.side_selected.emit(s))
            sides.addWidget(b)
            self.side_buttons[side] = b
            QShortcut(QKeySequence(key), self, activated=b.click)
        lay.addLayout(sides)
        steps = QVBoxLayout()
        steps.setSpacing(3)
        self.step_labels = {}
        for key, name in STEPS:
            lab = QLabel(name)
            lab.setAlignment(Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignVCenter)
            steps.addWidget(lab)
            self.step_labels[key] = lab
        lay.addLayout(steps)
        grid = QGridLayout()
        self.buttons: dict[str, QPushButton] = {}
        for i, (name, (text, key, obj)) in enumerate(ACTIONS.items()):
            b = QPushButton(f"{text}  [{key}]")
            if obj:
                b.setObjectName(obj)
            b.setMinimumHeight(BUTTON_PX)
            b.clicked.connect(lambda _=False, n=name: self.action.emit(n))
            QShortcut(QKeySequence(key), self, activated=lambda n=name: self._shortcut(n))
            grid.addWidget(b, i // 2, i % 2)
            self.buttons[name] = b
        lay.addLayout(grid)
        self.reason = QLabel("")              # why a key did nothing: shown a while, then gone
        self.reason.setWordWrap(True)
        self.reason.hide()                     # its room goes to the guidance below until needed
        lay.addWidget(self.reason)
        self._reason_timer = QTimer(self)
        self._reason_timer.setSingleShot(True)
        self._reason_timer.timeout.connect(lambda: (self.reason.setText(""), self.reason.hide()))
        self._scale = 1.0
        self._compact_steps = False
        self._last = ({}, None, None, {})
        self.set_scale(1.0)

    def set_compact_steps(self, compact: bool) -> None:
        """Show only the current step's line (all of them before a side is chosen, none when done)."""
        if bool(compact) != self._compact_steps:
            self._compact_steps = bool(compact)
            self.update_state(*self._last)

    def set_scale(self, scale: float) -> None:
        """Button heights and type for a window ``scale`` × 1080 px high (never below 48 px)."""
        self._scale = max(0.6, float(scale))
        px = max(48, int(round(BUTTON_PX * self._scale)))
        font = int(round(20 * self._scale))
        for b in [*self.buttons.values(), *self.side_buttons.values()]:
            b.setMinimumHeight(px)
            # a style sheet's min-height wins over setMinimumHeight (the theme's 36 px made these
            # 56 px high): the content's height is the button's less 8 + 8 padding and 2 + 2 border
            b.setStyleSheet(f"font-size: {font}px; padding: 8px 6px; min-height: {px - 20}px;")  # two fit a column
        self.reason.setStyleSheet(f"color: #c9a94a; font-size: {int(round(18 * self._scale))}px;")
        self.update_state(*self._last)

    def _shortcut(self, name: str):
        b = self.buttons[name]
        if b.isEnabled():
            b.click()
        else:
            self.reason.setText(f"{ACTIONS[name][0]}: {b.toolTip() or 'not available now'}")
            self.reason.show()
            self._reason_timer.start(int(REASON_S * 1000))

    def update_state(self, allowed: dict, side: str | None, step: str | None, counts: dict):
        """``allowed``: action -> (bool, reason); ``counts``: step -> shots of that step."""
        self._last = (allowed, side, step, counts)
        for name, b in self.buttons.items():
            ok, why = allowed.get(name, (False, "not available"))
            b.setEnabled(bool(ok))
            b.setToolTip("" if ok else why)
        for s, b in self.side_buttons.items():
            b.setChecked(s == side)
        for key, name in STEPS:
            n = counts.get(key, 0)
            lab = self.step_labels[key]
            lab.setText(f"{name}   ·   {n} shot{'s' if n != 1 else ''}" if key != "drill" else name)
            current = key == step
            style = _STEP_STYLE.format(font=int(round(21 * self._scale)), pad=int(round(2 * self._scale)),
                                       bg="#2456b8" if current else "#1b1f24",
                                       fg="#ffffff" if current else "#9aa0a6",
                                       border="#6d9cff" if current else "#2a2e33")
            if lab.styleSheet() != style:          # re-styling costs milliseconds: only on change
                lab.setStyleSheet(style)
            lab.setProperty("current", current)
            # compact: the current step only; when done, none (the side's summary takes the room)
            lab.setVisible(current or not self._compact_steps or (step not in self.step_labels and step != "done"))
