"""The stage: the images being worked on, large; the others as a strip of thumbnails.

Focus (decided by the engine, ``ProcedureState.focus``): ``hunting`` puts the live DRR and
the pending shot side by side across most of the height; ``views`` puts the accepted AP,
inlet and teardrop shots large (shared/notes/or-console-ux.md: the largest image per step,
the 3D view always secondary). Double-clicking an image, or F over it, shows it alone over
the whole stage; Esc (or another double-click) brings the stage back. Moving a panel only
re-parents it: its image, overlay and window/level stay. The 3D view never moves (VTK owns
a native window). GUI thread only.
"""

from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtGui import QCursor, QKeySequence, QShortcut
from PySide6.QtWidgets import QHBoxLayout, QStackedLayout, QVBoxLayout, QWidget

FOCUS = {"hunting": ("drr", "pending"), "views": ("ap", "inlet", "teardrop")}
STRIP_ORDER = ("drr", "pending", "ap", "inlet", "teardrop")


class Stage(QWidget):
    """``panels``: key -> ImagePanel; ``view3d``: the 3D widget (end of the strip)."""

    def __init__(self, panels: dict, view3d: QWidget, parent=None):
        super().__init__(parent)
        self.panels = dict(panels)
        self.view3d = view3d
        self.stack = QStackedLayout(self)
        normal = QWidget()
        v = QVBoxLayout(normal)
        v.setContentsMargins(0, 0, 0, 0)
        v.setSpacing(6)
        self.big_box, self.strip_box = QWidget(), QWidget()
        self.big = QHBoxLayout(self.big_box)
        self.strip = QHBoxLayout(self.strip_box)
        for lay in (self.big, self.strip):
            lay.setContentsMargins(0, 0, 0, 0)
            lay.setSpacing(6)
        v.addWidget(self.big_box, 1)
        v.addWidget(self.strip_box)
        self.full = QWidget()
        self.full_lay = QVBoxLayout(self.full)
        self.full_lay.setContentsMargins(0, 0, 0, 0)
        self.stack.addWidget(normal)
        self.stack.addWidget(self.full)
        self.focus = None
        self.fullscreen: str | None = None
        for key, p in self.panels.items():
            p.activated.connect(lambda k=key: self.toggle_fullscreen(k))
        QShortcut(QKeySequence("F"), self, activated=self._fullscreen_under_mouse)
        QShortcut(QKeySequence(Qt.Key.Key_Escape), self, activated=lambda: self.toggle_fullscreen(None))
        self.set_focus("hunting")

    STRIP_FRACTION = 0.27

    def resizeEvent(self, ev):
        super().resizeEvent(ev)
        self.strip_box.setFixedHeight(max(120, int(self.height() * self.STRIP_FRACTION)))

    def set_focus(self, focus: str) -> None:
        """Lay the panels out for ``focus`` ("hunting" | "views")."""
        if focus == self.focus:
            return
        self.focus = focus
        if self.fullscreen is not None:
            self.toggle_fullscreen(None)
        for lay in (self.big, self.strip):
            while lay.count():
                lay.takeAt(0)
        big = FOCUS.get(focus, FOCUS["hunting"])
        for key in big:
            # three side by side: the window/level strip only under the mouse (width for the image)
            self.panels[key].set_compact(False, "hover" if len(big) > 2 else "always")
            self.big.addWidget(self.panels[key], 1)
        for key in STRIP_ORDER:
            if key not in big:
                self.panels[key].set_compact(True)
                self.strip.addWidget(self.panels[key], 1)
        self.strip.addWidget(self.view3d, 2)
        # a widget moved to another parent is hidden until a queued show: show them now, or the
        # stage is blank until the event loop comes round (a grab or a busy GUI would see it)
        for w in (*self.panels.values(), self.view3d):
            if self.fullscreen is None or w is not self.panels.get(self.fullscreen):
                w.show()

    def big_keys(self) -> tuple[str, ...]:
        return FOCUS.get(self.focus, FOCUS["hunting"])

    def toggle_fullscreen(self, key: str | None) -> None:
        """Show panel ``key`` alone over the stage; None (or the same key again) goes back."""
        if self.fullscreen is not None:
            p = self.panels[self.fullscreen]
            self.full_lay.removeWidget(p)
            self.fullscreen = None
            f, self.focus = self.focus, None
            self.set_focus(f)                         # put every panel back in its place
            self.stack.setCurrentIndex(0)
            if key is None or p is self.panels.get(key):
                return
        if key is None:
            return
        p = self.panels[key]
        for lay in (self.big, self.strip):
            lay.removeWidget(p)
        p.set_compact(False)
        self.full_lay.addWidget(p)
        p.show()
        self.fullscreen = key
        self.stack.setCurrentIndex(1)

    def _fullscreen_under_mouse(self) -> None:
        pos = QCursor.pos()
        for key, p in self.panels.items():
            if p.isVisible() and p.rect().contains(p.mapFromGlobal(pos)):
                self.toggle_fullscreen(key)
                return
        self.toggle_fullscreen(self.big_keys()[-1])
