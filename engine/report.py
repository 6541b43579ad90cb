"""The session report: Table I of the paper for a recorded session, as a dict (``report/1``,
DESIGN.md "CLI contract"), a text table, CSV, and (with :mod:`engine.report_html`) HTML.

Counting rules are :mod:`engine.workflow_counts`': every exposure of a view counts in that
view's ``xrays`` (verification shots included and also broken out as ``verification``), a
side's ``total_xrays`` is the sum of its views, a shared bilateral shot counts under both
sides and once in ``shots_on_disk`` / ``shots_counted`` (the distinct shots counted: every
shot on disk plus any journaled shot missing from it). A side never selected is absent.
Timers stop at the session's last journaled time. Fluoroscopy time is an estimate (the
configured exposure per shot). Patient identity appears only when asked for. Any thread.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from engine.report_setup import format_setup_lines, setup_section
from engine.session_store import FILE_MODE, PATIENT_FILE, fsync_dir, make_private_dir, to_json
from engine.workflow_counts import totals
from engine.workflow_model import ACCEPTED, PHASES, SIDES, VIEW_NAMES, VIEWS

SCHEMA = "report/1"
NOTICE = "Research use only — not for clinical use"


def build_report(session, include_patient_identity: bool = False) -> dict:
    """The ``report/1`` dict of a session opened with ``Session.open`` (read-only is fine)."""
    wf, h = session.workflow, session.header
    sides = {}
    for side in SIDES:
        if not wf.sides[side].started:
            continue
        summary = wf.summary(side, now=session.last_t)
        summary["max_safe_diameter_mm"] = session.assessments.get(side)
        summary["predicted_safe_diameter_mm"] = getattr(session, "predicted_assessments", {}).get(side)
        summary["accepted_verification_shots"] = [r.shot_id for r in wf.shots.values()
                                                   if r.tag.purpose == "verification"
                                                   and r.status.get(side) == ACCEPTED]
        sides[side] = summary
    report = {
        "schema": SCHEMA,
        "research_use_only": True,
        "notice": NOTICE,
        "session": {"id": session.id, "started_utc": h.get("started_utc"),
                    "software_version": h.get("software_version"),
                    "config_sha256": (h.get("config") or {}).get("sha256"),
                    "calibration_sha256": h.get("calibration_sha256", {}), "ct_sha256": h.get("ct_sha256"),
                    "exposure_s_per_shot": session.workflow.exposure_s,
                    "closed_cleanly": session.closed_cleanly, "duration_s": round(session.last_t, 3)},
        "sides": sides,
        "totals": totals(wf.shots.values()),
        "shots_on_disk": len(session.shots_on_disk),
        "shots_counted": len(wf.shots),
        "missing_on_disk": list(session.missing_on_disk),
        "problems": list(session.problems),
        "setup": setup_section(session),
    }
    if include_patient_identity:
        try:
            report["patient"] = json.loads((session.folder / PATIENT_FILE).read_bytes())
        except (OSError, ValueError):
            report["patient"] = None
    return report


def _mm(d, length: str) -> str:
    return "-" if not d or d.get(length) is None else f"{d[length]:.2f} mm"


def format_text(report: dict) -> str:
    """A Table-I-like text table, then the breakdown by purpose and the time per phase."""
    s = report["session"]
    lines = [f"X-GuideAR session report - {report['notice']}",
             f"session {s['id']}  started {s['started_utc']}  software {s['software_version']}", "",
             "X-rays per view (verification shots included; in brackets)"]
    head = f"{'Side':<7}{'AP':>8}{'Inlet':>8}{'Teardrop':>10}{'Total':>7}{'Fluoro (est.)':>15}" \
           f"{'Total time':>12}{'Max safe diameter, 60 mm':>27}{'90 mm':>10}"
    lines += [head, "-" * len(head)]
    for side, d in report["sides"].items():
        cells = "".join(f"{v['xrays']} ({v['verification']})".rjust(w)
                        for v, w in zip(d["views"].values(), (8, 8, 10)))
        md = d["max_safe_diameter_mm"]
        lines.append(f"{side.capitalize():<7}{cells}{d['total_xrays']:>7}"
                     f"{d['fluoro_time_s_estimated']:>14.2f}s{d['total_time_s']:>11.1f}s"
                     f"{_mm(md, '60'):>27}{_mm(md, '90'):>10}")
    if not report["sides"]:
        lines.append("(no side was started)")
    for side, d in report["sides"].items():
        pd = d.get("predicted_safe_diameter_mm")
        if pd:
            lines.append(f"{side.capitalize()}: max safe diameter predicted at Start drilling "
                         f"{_mm(pd, '60')} (60 mm), {_mm(pd, '90')} (90 mm)")
    lines += ["", f"{'Side':<7}{'View':<10}{'X-rays':>7}{'hunting':>9}{'verif.':>8}{'accepted':>10}"
                  f"{'rejected':>10}{'retaken':>9}{'pending':>9}"]
    for side, d in report["sides"].items():
        for view, c in d["views"].items():
            lines.append(f"{side:<7}{VIEW_NAMES[view]:<10}{c['xrays']:>7}{c['by_purpose']['hunting']:>9}"
                         f"{c['verification']:>8}{c['accepted']:>10}{c['rejected']:>10}{c['retaken']:>9}"
                         f"{c['pending']:>9}")
    lines += ["", f"{'Side':<7}" + "".join(f"{p:>17}" for p in PHASES) + f"{'total':>10}"]
    for side, d in report["sides"].items():
        lines.append(f"{side:<7}" + "".join(f"{d['phase_times_s'][p]:>16.1f}s" for p in PHASES)
                     + f"{d['total_time_s']:>9.1f}s")
    t = report["totals"]
    lines += ["", f"distinct X-rays {t['xrays']} (calibration {t['calibration_xrays']}, no side "
                  f"{t['unassigned_xrays']}), fluoroscopy {t['fluoro_time_s_estimated']:.2f} s (estimated); "
                  f"shots on disk {report['shots_on_disk']}, counted {report['shots_counted']}"]
    lines += format_setup_lines(report.get("setup") or {})
    if "patient" in report:
        lines.append(f"patient: {report['patient']}")
    lines += [f"problem: {p}" for p in report["problems"]]
    return "\n".join(lines) + "\n"


CSV_VIEW_FIELDS = ("xrays", "hunting", "verification", "accepted", "rejected", "retaken", "pending")


def format_csv(report: dict) -> str:
    """One row per side (Table I's row): per-view counts, totals, phase times, diameters."""
    cols = ["side", "status"] + [f"{v}_{f}" for v in VIEWS for f in CSV_VIEW_FIELDS] + \
        ["total_xrays", "fluoro_time_s_estimated"] + [f"{p}_s" for p in PHASES] + \
        ["total_time_s", "max_safe_diameter_60_mm", "max_safe_diameter_90_mm",
         "predicted_safe_diameter_60_mm", "predicted_safe_diameter_90_mm", "notice"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for side, d in report["sides"].items():
        row = [side, d["status"]]
        for v in VIEWS:
            c = d["views"][v]
            row += [c["by_purpose"]["hunting"] if f == "hunting" else c[f] for f in CSV_VIEW_FIELDS]
        md = d["max_safe_diameter_mm"] or {}
        row += [d["total_xrays"], d["fluoro_time_s_estimated"]] + [d["phase_times_s"][p] for p in PHASES]
        pd = d.get("predicted_safe_diameter_mm") or {}
        row += [d["total_time_s"], md.get("60", ""), md.get("90", ""), pd.get("60", ""), pd.get("90", ""),
                report["notice"]]
        w.writerow(row)
    return buf.getvalue()


def write_exports(report: dict, session, folder) -> dict[str, Path]:
    """Write report.json, report.csv and report.html (self-contained) into ``folder``, all
    three or none (``engine.staged_files``; a folder this call created is removed again on
    failure). Raises OSError, or ``OutputPathError`` for a target that is a folder."""
    from engine.report_html import render_html
    from engine.staged_files import StagedFiles, check_target

    folder = Path(folder)
    out = {"json": folder / "report.json", "csv": folder / "report.csv", "html": folder / "report.html"}
    blobs = {"json": to_json(report), "csv": format_csv(report).encode("utf-8"),
             "html": render_html(report, session).encode("utf-8")}
    if folder.is_dir():
        for p in out.values():
            check_target(p, "--export")
    created = [p for p in (folder, *folder.parents) if not p.exists()]
    try:
        make_private_dir(folder)
        with StagedFiles(mode=FILE_MODE) as staged:
            for key, path in out.items():
                staged.temp(path).write_bytes(blobs[key])
            staged.commit()
    except OSError:
        for p in created:              # innermost first; only folders this call made, if empty
            try:
                p.rmdir()
            except OSError:
                break
        raise
    fsync_dir(folder)
    return out
