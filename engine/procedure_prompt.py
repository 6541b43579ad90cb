"""What the console tells the surgeon to do now, and which images it puts large.

One line per state of the workflow (the next thing to do, in the surgeon's words) and the
stage's focus: ``hunting`` — the live DRR and the pending shot large, while a view is being
found or verified; ``views`` — the three accepted views large, while the cannula is aligned
and the hole drilled (DESIGN.md layout; shared/notes/or-console-ux.md). Pure; any thread.
"""

from __future__ import annotations

from typing import Optional

from engine.workflow_model import VIEW_NAMES, VIEWS


def focus(step: Optional[str]) -> str:
    """``hunting`` (live DRR + pending shot large) or ``views`` (AP, inlet, teardrop large)."""
    return "views" if step in ("drill", "done") else "hunting"


def prompt(side: Optional[str], step: Optional[str], view_state: Optional[str], drilling: bool,
           verify_view: Optional[str] = None, capture_from_console: bool = True, both_done: bool = False) -> str:
    """The next thing to do, one line. ``both_done``: the left and the right side are done."""
    take = "Capture" if capture_from_console else "take the X-ray at the C-arm"
    if side is None:
        return "Select the side: LEFT or RIGHT"
    if step in VIEWS:
        name = VIEW_NAMES[step]
        if view_state == "pending":
            return f"Accept or Reject the {name} shot"
        if view_state == "accepted":
            return f"{name} accepted — Next"
        return f"Find the {name} view on the live DRR, then {take}"
    if step == "drill":
        if drilling:
            return "Drilling — press Drilling done when the drill is in"
        return "Align the cannula on the three views, then Start drilling"
    if step == "verify":
        v = VIEW_NAMES.get(verify_view or "", "a")
        if view_state == "pending":
            return "Accept or Reject the verification shot"
        return f"Verify: find the {v} view, {take}, Accept"
    if step == "done":
        if both_done:
            return "Both sides complete — export the report (File menu)"
        return f"{side.upper()} side complete — select the other side, or export the report (File menu)"
    return ""
