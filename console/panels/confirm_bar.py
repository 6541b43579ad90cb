"""A question from the procedure, in the window, with one big button per answer — never modal.

The engine asks (``engine.procedure_events.ConfirmRequest``); this bar shows the text and
the answers and emits ``answered(id, answer)``; the GUI thread is never blocked waiting,
and a script answers by clicking the same button a person would. GUI thread only.
"""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import QHBoxLayout, QLabel, QPushButton, QSizePolicy, QWidget


class ConfirmBar(QWidget):
    """Hidden until :meth:`ask`; ``ask(None)`` hides it. ``buttons``: answer -> QPushButton."""

    answered = Signal(int, str)

    def __init__(self, parent=None):
        super().__init__(parent, objectName="confirm-bar")
        lay = QHBoxLayout(self)
        lay.setContentsMargins(10, 6, 10, 6)
        self.text = QLabel("", objectName="confirm-text")
        self.text.setWordWrap(True)
        self.text.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Preferred)
        lay.addWidget(self.text, 1)
        self._lay = lay
        self.buttons: dict[str, QPushButton] = {}
        self.request_id: int | None = None
        self.hide()

    def ask(self, request) -> None:
        """Show ``request`` (a ConfirmRequest) or hide the bar (None)."""
        if request is None:
            self.request_id = None
            self.hide()
            return
        if request.id == self.request_id:
            return
        for b in self.buttons.values():
            self._lay.removeWidget(b)
            b.deleteLater()
        self.buttons = {}
        self.request_id = request.id
        self.text.setText(request.text)
        for answer, label in request.options:
            b = QPushButton(label, objectName=f"confirm-{answer}")
            b.setMinimumHeight(64)
            b.setMinimumWidth(180)
            b.setFocusPolicy(Qt.FocusPolicy.NoFocus)
            b.clicked.connect(lambda _=False, rid=request.id, a=answer: self.answered.emit(rid, a))
            self._lay.addWidget(b)
            self.buttons[answer] = b
        self.show()
