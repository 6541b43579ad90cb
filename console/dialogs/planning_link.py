"""The planning dialog on a running stack: the planning events it paints, its actions sent on.

Events are kept as they come (each side's plan and slices, the last progress), so a dialog
opened later shows the plans at once; the dialog's requests become ``procedure.do(name,
arg)``. One per controller: ``detach`` closes the dialog with the stack. GUI thread only.
"""

from __future__ import annotations

from console.dialogs.planning import PlanningDialog
from engine.plan_events import PlanEvent, PlanExportEvent, PlanProgressEvent, PlanSlicesEvent

PLAN_EVENTS = (PlanEvent, PlanSlicesEvent, PlanProgressEvent, PlanExportEvent)


class PlanningLink:
    """``on_event`` for the bridge (PLAN_EVENTS); ``open(side)`` from the "Plan…" menu."""

    def __init__(self, win, procedure, session_folder: str = ""):
        self.win, self.procedure, self.session_folder = win, procedure, str(session_folder)
        self.dialog: PlanningDialog | None = None
        self.kept: dict = {}

    def open(self, side: str | None = None) -> PlanningDialog:
        if self.dialog is None:
            self.dialog = PlanningDialog(self.win, self.session_folder)
            self.dialog.action.connect(self.procedure.do)
            self.dialog.finished.connect(self._closed)
            for ev in self.kept.values():
                self._paint(ev)
        self.dialog.show()
        self.dialog.raise_()
        self.dialog.set_side(side or self.dialog.side)      # asks the engine for its slices
        return self.dialog

    def _closed(self, _result=0) -> None:
        for side in ("left", "right"):                      # no slices while nobody looks
            self.procedure.do("plan_slices", {"side": side, "watch": False})

    def on_event(self, ev) -> None:
        if isinstance(ev, (PlanEvent, PlanSlicesEvent)):
            self.kept[(type(ev), ev.side)] = ev
        if self.dialog is not None:
            self._paint(ev)

    def _paint(self, ev) -> None:
        d = self.dialog
        {PlanEvent: d.show_plan, PlanSlicesEvent: d.show_slices, PlanProgressEvent: d.show_progress,
         PlanExportEvent: d.show_export}[type(ev)](ev)

    def detach(self) -> None:
        if self.dialog is not None:
            self.dialog.finished.disconnect(self._closed)
            self.dialog.close()
            self.dialog.deleteLater()
            self.dialog = None
