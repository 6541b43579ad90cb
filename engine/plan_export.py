"""Plans and achieved trajectories written as 3D Slicer line markups (``.mrk.json``, LPS mm).

One file per side's plan (``plan_<side>.mrk.json``: points "entry" and "target") and per
journaled achieved trajectory (``achieved_<side>.mrk.json``: "entry" where the drilled axis
entered the bone and "tip" a screw length along it), so that Slicer opens them over the CT
in the right place (``engine.markups``). Each file is written by a rename: a failure leaves
no half-written file. Any thread (the procedure calls it on its own, reading the session).
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

from engine.plan_events import PlanExportEvent
from engine.planning import Plan, export_plan, export_trajectory
from engine.procedure_events import MessageEvent


def export_markups(folder, plans: Mapping, achieved: Mapping, length_mm: float = 90.0,
                   diameters: Mapping | None = None) -> list[Path]:
    """Write ``plans`` (side -> PlanInfo) and ``achieved`` (side -> the journaled facts of
    the achieved trajectory: ``entry_mm``, ``direction``) into ``folder`` (created when
    missing); ``length_mm`` the exported screw's length; ``diameters`` side -> {"60": d, ...}
    for the achieved files' description. Returns the paths; OSError when the disk fails,
    ValueError for a trajectory without usable points."""
    folder = Path(folder).expanduser()
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for side in sorted(plans):
        p = plans[side]
        out.append(export_plan(folder / f"plan_{side}.mrk.json",
                               Plan(p.entry, p.target, p.name or f"S2AI {side} plan")))
    for side in sorted(achieved):
        facts = achieved[side]
        if "entry_mm" not in facts or "direction" not in facts:
            raise ValueError(f"the {side} achieved trajectory has no entry and direction in the session")
        d = (diameters or {}).get(side) or {}
        note = "; ".join(f"max safe diameter {k} mm screw: {v:.2f} mm" for k, v in sorted(d.items(),
                                                                                      key=lambda kv: float(kv[0])))
        out.append(export_trajectory(folder / f"achieved_{side}.mrk.json", f"S2AI {side} achieved",
                                     facts["entry_mm"], facts["direction"], length_mm, note))
    return out


def export_session(folder, plans: Mapping, session, length_mm: float, t: float) -> tuple:
    """:func:`export_markups` of ``plans`` and ``session``'s achieved trajectories (the
    procedure's thread: it reads the session) as the events to publish: a PlanExportEvent
    and a MessageEvent for the operator (the error, when the disk or the session's facts
    would not do)."""
    folder = str(folder)
    try:
        paths = export_markups(folder, plans, session.trajectories["achieved"], length_mm, session.assessments)
    except (OSError, ValueError) as exc:
        return (PlanExportEvent(t, folder, (), f"not written: {exc}"),
                MessageEvent(t, "error", f"plans not exported: {exc}"))
    return (PlanExportEvent(t, folder, tuple(str(p) for p in paths)),
            MessageEvent(t, "info", f"{len(paths)} Slicer markups written to {folder}"))
