"""The left column's live read-outs: where the C-arm must go, and what the cannula would give.

``GuidancePanel`` paints a ``GuidanceEvent`` (the move left per C-arm joint, in the C-arm's
own terms, large enough for the radiographer across the room; VIEW REACHED when every
joint is within tolerance). ``AssessmentPanel`` paints an ``AssessmentEvent`` (the maximum
safe screw diameter for 60 and 90 mm screws along the cannula's axis now, where the
corridor is narrowest, the verdict in words and colour — never colour alone). Both decide
nothing: the engine computed every number. GUI thread only.
"""

from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QGridLayout, QLabel, QVBoxLayout, QWidget

from console.panels.pacer import Pacer
from console.panels.unchanged import set_style, set_text
from engine.workflow_model import VIEW_NAMES

VERDICT = {"ok": ("#009E73", "OK"), "tight": ("#E69F00", "TIGHT"), "breach": ("#D55E00", "BREACH")}
JOINT_ORDER = ("orbital", "angular", "lift", "inout", "wigwag")
# the move-left numbers repaint at most this often: they come at tracker rate, nobody reads
# 60 numbers a second, and each repaint of the column's labels cost the GUI thread ~2 ms a
# frame; a new side, view, mode or status and "view reached" (either way) paint at once
GUIDE_HZ = 10.0


class _Box(QWidget):
    def __init__(self, title: str, parent=None):
        super().__init__(parent, objectName="readout")
        self.lay = QVBoxLayout(self)
        self.lay.setContentsMargins(8, 6, 8, 6)
        self.lay.setSpacing(2)
        self.title = QLabel(title, objectName="readout-title")
        self.title.setWordWrap(True)
        self.lay.addWidget(self.title)
        self.scale = 1.0

    def set_scale(self, scale: float) -> None:
        self.scale = scale
        self.setStyleSheet(f"QLabel#readout-title {{ font-size: {int(round(22 * scale))}px; font-weight: 800; }}"
                           f"QLabel {{ font-size: {int(round(22 * scale))}px; }}")


class GuidancePanel(_Box):
    """The C-arm's remaining move to the target view."""

    def __init__(self, parent=None):
        super().__init__("C-ARM", parent)
        self.grid = QGridLayout()
        self.grid.setHorizontalSpacing(10)
        self.grid.setColumnStretch(2, 1)
        self.lay.addLayout(self.grid)
        self.rows: dict[str, tuple[QLabel, QLabel, QLabel]] = {}
        for r, joint in enumerate(JOINT_ORDER):
            cells = (QLabel(joint), QLabel("—"), QLabel(""))
            cells[1].setAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
            cells[2].setWordWrap(True)      # "counter-clockwise seen from above" must not widen the column
            for c, w in enumerate(cells):
                self.grid.addWidget(w, r, c)
            self.rows[joint] = cells
        self.reached = QLabel("", objectName="reached")
        self.reached.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.lay.addWidget(self.reached)
        self.note = QLabel("")
        self.note.setWordWrap(True)
        self.lay.addWidget(self.note)
        self._painted_key = None
        self._pacer = Pacer(GUIDE_HZ, self._paint, self)
        self.hide()

    def show_event(self, ev) -> None:
        """Show a GuidanceEvent (``mode`` "off": hide): now, or the latest one when
        1/GUIDE_HZ s have passed since the last paint (at once on a change of kind)."""
        if ev is None or ev.mode == "off":
            self.clear()
            return
        self._pacer.offer(ev, at_once=self._key(ev) != self._painted_key)

    def clear(self) -> None:
        """Hide, with nothing left to paint."""
        self._pacer.cancel()
        self._painted_key = None
        self.hide()

    @staticmethod
    def _key(ev) -> tuple:
        return ev.side, ev.mode, ev.view, ev.status, ev.reached

    def _paint(self, ev) -> None:
        self._painted_key = self._key(ev)
        self.show()
        name = VIEW_NAMES.get(ev.view, ev.view or "").upper()
        set_text(self.title, f"RETURN TO {name}" if ev.mode == "return" else f"C-ARM TO {name}")
        if ev.status != "ok":
            for cells in self.rows.values():
                for w in cells:
                    set_text(w, "")
            set_text(self.reached, "")
            set_text(self.note, ev.reason or ev.status)
            return
        set_text(self.note, "")
        by_joint = {d.joint: d for d in ev.deltas}
        for joint, (lab, val, hint) in self.rows.items():
            d = by_joint.get(joint)
            if d is None:
                set_text(lab, "")
                set_text(val, "")
                set_text(hint, "")
                continue
            colour = "#9aa0a6" if d.reached else "#ffd479"
            set_text(lab, d.label)
            unit = "°" if d.unit == "deg" else f" {d.unit}"
            set_text(val, f"<span style='color:{colour}; font-weight:800'>"
                          f"{'✓' if d.reached else f'{d.delta:+.1f}{unit}'}</span>")
            set_text(hint, "" if d.reached else d.hint)
        if ev.reached:
            set_text(self.reached, "VIEW REACHED")
            set_style(self.reached, f"background: #009E73; color: white; font-weight: 800; border-radius: 6px;"
                                    f" font-size: {int(round(30 * self.scale))}px; padding: 4px;")
        else:
            set_text(self.reached, "")
            set_style(self.reached, "")


class AssessmentPanel(_Box):
    """The predicted (live) or achieved safe screw diameter."""

    def __init__(self, parent=None):
        super().__init__("PREDICTED SCREW", parent)
        self.values = QLabel("")
        self.values.setTextFormat(Qt.TextFormat.RichText)
        self.values.setWordWrap(True)
        self.lay.addWidget(self.values)
        self.verdict = QLabel("", objectName="verdict")
        self.verdict.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.verdict.setWordWrap(True)        # never wider than the column (it would clip the rest)
        self.lay.addWidget(self.verdict)
        self.achieved = QLabel("")
        self.achieved.setWordWrap(True)
        self.lay.addWidget(self.achieved)
        self.hide()

    def show_event(self, ev) -> None:
        """Paint a live AssessmentEvent."""
        self.show()
        if ev.status != "ok":
            set_text(self.values, ev.reason or ev.status.replace("_", " "))
            set_text(self.verdict, "")
            set_style(self.verdict, "")
            return
        d, n = ev.diameters_mm, ev.narrowest_depth_mm or {}
        rows = [f"Ø max {L} mm screw: <b>{d[L]:.1f} mm</b>" + (f" (narrowest at {n[L]:.0f} mm)" if L in n else "")
                for L in sorted(d, key=float)]
        if getattr(ev, "plan_angle_deg", None) is not None:      # the engine's comparison with the plan
            rows.append(f"vs plan: <b>{ev.plan_angle_deg:.1f}°</b>, entry <b>{ev.plan_entry_mm:.1f} mm</b> away")
        set_text(self.values, "<br>".join(rows))
        colour, word = VERDICT.get(ev.verdict, ("#3c444f", (ev.verdict or "").upper()))
        set_text(self.verdict, f"{word} for a {ev.planned_diameter_mm:g} mm screw")
        set_style(self.verdict, f"background: {colour}; color: white; font-weight: 800; border-radius: 6px;"
                                f" font-size: {int(round(26 * self.scale))}px; padding: 4px;")

    def show_achieved(self, safe: dict | None) -> None:
        """The side's journaled predicted / achieved diameters (ProcedureState.safe_diameters)."""
        if not safe:
            self.achieved.setText("")
            return
        parts = []
        for kind in ("predicted", "achieved"):
            v = safe.get(kind)
            if v:
                parts.append(f"{kind}: " + ", ".join(f"{L} mm → {x:.1f}" for L, x in sorted(v.items(), key=lambda kv: float(kv[0]))))
        self.achieved.setText("<br>".join(parts))
