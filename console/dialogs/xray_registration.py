"""Register from X-rays: the run's progress, then per shot the X-ray, the DRR's edges over it
and a checkerboard, the similarities and the trust verdict; Accept, Reject, Cancel.

A non-modal dialog: shown with ``show()`` (never ``exec()``), it blocks nothing and waits
for nothing. It decides nothing either: the engine (``engine.procedure_xray_registration``)
publishes the run (``XrayRegistrationProgress``, ``XrayRegistrationEvent`` with its images
as displayed) and what may be pressed (``ProcedureState.allowed``, with the reason a button
is disabled — a refused result cannot be accepted); buttons emit ``action(name)``, the
procedure action the controller forwards. GUI thread only.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QColor, QFont, QImage, QPainter, QPixmap
from PySide6.QtWidgets import (QDialog, QGridLayout, QHBoxLayout, QLabel, QProgressBar, QPushButton, QSizePolicy,
                               QVBoxLayout, QWidget)

from console.panels.banner import Banner

# button -> (procedure action, text, object name for the style sheet)
BUTTONS = {"start": ("register_xray", "Register again", ""),
           "cancel": ("cancel_xray_registration", "Cancel", ""),
           "accept": ("accept_xray_registration", "Accept registration", "accept"),
           "reject": ("reject_xray_registration", "Reject", "reject")}
COLUMNS = (("shot", "X-RAY"), ("edges", "DRR EDGES ON THE X-RAY"), ("checkerboard", "CHECKERBOARD X-RAY / DRR"))
STATUS_TEXT = {"running": "Registering…", "done": "Result — check the overlays, then accept or reject",
               "accepted": "Accepted: the CT is registered from these X-rays",
               "rejected": "Rejected: the registration in use is kept", "cancelled": "Cancelled",
               "failed": "Failed"}
BUTTON_PX = 64
LABEL_RGB = (255, 200, 60)          # the edge letters, as on the image panels


class ReviewImage(QLabel):
    """One review picture (uint8 grey or RGB, as displayed) scaled to fit, with its edges'
    patient-direction letters (its caption is the column's header and its tooltip, never
    drawn over the image); a plain pixmap: cheap to make and to show."""

    def __init__(self, caption: str, image: np.ndarray, labels=None, parent=None):
        super().__init__(parent)
        self.caption, self.labels = caption, dict(labels or {})
        a = np.ascontiguousarray(image)
        self.image = a
        fmt = QImage.Format.Format_RGB888 if a.ndim == 3 else QImage.Format.Format_Grayscale8
        self._qimage = QImage(a.data, a.shape[1], a.shape[0], a.strides[0], fmt).copy()
        self.setMinimumSize(160, 160)
        self.setToolTip(caption)
        # Ignored: the pixmap's size must not feed back into the layout (rows of unequal height)
        self.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Ignored)
        self.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.setStyleSheet("border: 2px solid #8a9099; border-radius: 6px;")

    def resizeEvent(self, ev):
        super().resizeEvent(ev)
        self._paint()

    def _paint(self) -> None:
        side = max(16, min(self.width(), self.height()) - 8)
        pm = QPixmap.fromImage(self._qimage).scaled(side, side, Qt.AspectRatioMode.KeepAspectRatio,
                                                   Qt.TransformationMode.SmoothTransformation)
        p = QPainter(pm)
        p.setPen(QColor(*LABEL_RGB))
        p.setFont(QFont("Sans", max(9, side // 22), QFont.Weight.Bold))
        r = pm.rect().adjusted(4, 4, -4, -4)
        for edge, flag in (("top", Qt.AlignmentFlag.AlignTop | Qt.AlignmentFlag.AlignHCenter),
                           ("bottom", Qt.AlignmentFlag.AlignBottom | Qt.AlignmentFlag.AlignHCenter),
                           ("left", Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignVCenter),
                           ("right", Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)):
            if self.labels.get(edge):
                p.drawText(r, flag, self.labels[edge])
        p.end()
        self.setPixmap(pm)


class XrayRegistrationDialog(QDialog):
    """``show_progress``, ``show_event`` and ``update_allowed`` paint; ``action(name)`` asks."""

    action = Signal(str)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setWindowTitle("Register from X-rays — research use only, not for clinical use")
        self.setModal(False)
        self.setWindowModality(Qt.WindowModality.NonModal)
        self.run: int | None = None
        self.run_status: str | None = None
        self.rows: list[dict] = []           # per shot: its label and pictures
        self.header: dict = {}                # the pictures' column headers
        lay = QVBoxLayout(self)
        self.status = QLabel("No registration from X-rays yet", objectName="title")
        self.status.setStyleSheet("font-size: 24px; font-weight: 800;")
        self.start_text = QLabel("")
        self.start_text.setWordWrap(True)
        lay.addWidget(self.status)
        lay.addWidget(self.start_text)
        line = QHBoxLayout()
        self.progress = QProgressBar()
        self.progress.setRange(0, 1000)
        self.stage = QLabel("")
        self.similarity = QLabel("")
        line.addWidget(self.progress, 2)
        line.addWidget(self.stage, 2)
        line.addWidget(self.similarity, 1)
        lay.addLayout(line)
        self.verdict = Banner()
        lay.addWidget(self.verdict)
        self.grid_host = QWidget()
        self.grid = QGridLayout(self.grid_host)
        self.grid.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.grid_host, 1)
        self.reason = QLabel("")
        self.reason.setWordWrap(True)
        self.reason.setStyleSheet("color: #c9a94a; font-size: 18px;")
        lay.addWidget(self.reason)
        buttons = QHBoxLayout()
        self.buttons: dict[str, QPushButton] = {}
        for key, (name, text, obj) in BUTTONS.items():
            b = QPushButton(text)
            if obj:
                b.setObjectName(obj)
            b.setMinimumHeight(BUTTON_PX)
            b.setEnabled(False)
            b.clicked.connect(lambda _=False, n=name: self.action.emit(n))
            self.buttons[key] = b
        self.buttons["close"] = close = QPushButton("Close")
        close.setMinimumHeight(BUTTON_PX)
        close.clicked.connect(self.hide)
        # Accept and Reject far apart (or-console-ux.md): accept left, reject and the rest right
        buttons.addWidget(self.buttons["accept"], 2)
        buttons.addStretch(1)
        for key in ("reject", "cancel", "start", "close"):
            buttons.addWidget(self.buttons[key], 1)
        lay.addLayout(buttons)
        self.resize(1400, 900)

    # -- painting ------------------------------------------------------------------------
    def update_allowed(self, allowed) -> None:
        """Enable each button from ``ProcedureState.allowed``; the disabled ones say why."""
        reasons = []
        for key, (name, text, _) in BUTTONS.items():
            ok, why = allowed.get(name, (False, "not available"))
            b = self.buttons[key]
            b.setEnabled(bool(ok))
            b.setToolTip("" if ok else why)
            if key == "accept" and not ok and self.run_status == "done" and why:
                reasons.append(f"{text}: {why}")           # a refused result: why it cannot be used
        self.reason.setText("\n".join(reasons))

    def show_progress(self, ev) -> None:
        """An ``XrayRegistrationProgress`` of the run on screen."""
        if self.run is not None and ev.run != self.run:
            return
        self.progress.setValue(int(round(1000 * min(1.0, max(0.0, ev.fraction)))))
        self.stage.setText(ev.stage)
        self.similarity.setText(f"similarity {ev.similarity:.3f} · {ev.evaluations} DRR sets")

    def show_event(self, ev) -> None:
        """An ``XrayRegistrationEvent``: status, start, and (once done) the result."""
        new_run = ev.run != self.run
        self.run, self.run_status = ev.run, ev.status
        self.status.setText(f"Run {ev.run}: {STATUS_TEXT.get(ev.status, ev.status)}")
        self.start_text.setText(f"Shots {', '.join(ev.shot_ids)} · {ev.start_text}"
                                + (f"\n{ev.message}" if ev.message else ""))
        if ev.status == "running":
            if new_run:
                self.progress.setValue(0)
                self.stage.setText("starting")
                self.similarity.setText("")
                self.verdict.say(None)
                self._clear_rows()
            return
        self.progress.setValue(1000 if ev.status in ("done", "accepted", "rejected") else self.progress.value())
        self.stage.setText(ev.status)
        if ev.similarity is not None:
            self.similarity.setText(f"similarity {ev.similarity:.3f} · {ev.seconds:.1f} s · moved "
                                    f"{ev.moved_mm:.1f} mm from the start")
        if ev.status == "failed":
            self.verdict.say(ev.message, "error")
        elif ev.similarity is not None:
            self.verdict.say("TRUSTED: the trust checks passed" if ev.trusted else
                             "REFUSED — cannot be used: " + "; ".join(ev.reasons), "info" if ev.trusted else "error")
        if ev.reviews and (new_run or not self.rows):
            self._show_reviews(ev.reviews)

    def _clear_rows(self) -> None:
        for row in self.rows + [self.header]:
            for w in row.values():
                self.grid.removeWidget(w)
                w.deleteLater()
        self.rows, self.header = [], {}

    def _show_reviews(self, reviews) -> None:
        self._clear_rows()
        for c, (key, caption) in enumerate(COLUMNS, start=1):
            self.header[key] = h = QLabel(caption, alignment=Qt.AlignmentFlag.AlignCenter)
            h.setStyleSheet("font-size: 16px; font-weight: 700; color: #c8ccd2;")
            self.grid.addWidget(h, 0, c)
            self.grid.setColumnStretch(c, 1)
        for r, rv in enumerate(reviews, start=1):
            label = QLabel(f"<b>{(rv.view or '').upper()}</b> · shot {rv.shot_id}<br>similarity "
                           f"<b>{rv.similarity:.3f}</b><br>" + ("" if rv.disagreement_mm is None else
                                                             f"alone it moves {rv.disagreement_mm:.2f} mm"))
            label.setTextFormat(Qt.TextFormat.RichText)
            label.setStyleSheet("font-size: 18px;")
            self.grid.addWidget(label, r, 0)
            self.grid.setRowStretch(r, 1)
            row = {"label": label}
            for c, (key, caption) in enumerate(COLUMNS, start=1):
                w = ReviewImage(f"{caption} · {(rv.view or '').upper()}", getattr(rv, key), rv.labels)
                self.grid.addWidget(w, r, c)
                row[key] = w
            self.rows.append(row)
