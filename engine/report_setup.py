"""The report's ``setup`` section: what a session's geometry rested on, as it was journaled.

- ``registration``: the last registration set while running (``method``, ``fre_mm`` and the
  marker definition's SHA-256 for ``markers``; for ``xray`` the ``similarity``, per-shot
  similarities, ``seconds``, the ``shot_ids`` and where it ``start``-ed; or the ``error``
  when it failed), or None when the session ran on the config's (then see
  ``session.config_sha256``);
- ``xray_registrations_not_used``: registrations from X-rays rejected, refused, cancelled or
  failed (``outcome`` and ``similarity`` each);
- ``calibrations``: each calibration accepted while running, in order (kind, file, method,
  SHA-256, and the errors its record gives: reprojection px / mm at the isocentre, pivot
  RMS, spin RMS, divot check).
The calibration files a session started with are in ``session.calibration_sha256``. Pure;
any thread.
"""

from __future__ import annotations

XRAY_KEYS = ("similarity", "seconds", "shot_ids", "trusted")
ERROR_KEYS = ("rms_px", "rms_mm_iso", "shots_used", "pivot_rms_mm", "pivot_poses", "spin_rms_deg", "check_error_mm")


def setup_section(session) -> dict:
    """``{"registration": {...} | None, "calibrations": [...]}`` of a (read) session."""
    regs = getattr(session, "registrations", [])
    reg = None
    if regs:
        last = regs[-1]
        d = last.get("details") or {}
        reg = {"method": last.get("method"), "known": last.get("T_P_Pre") is not None,
               **{k: d[k] for k in ("fre_mm", "marker_sha256", "error", "warnings") + XRAY_KEYS if k in d}}
        if last.get("method") == "xray":
            reg["start"] = (d.get("start") or {}).get("method")
            reg["shots"] = [{"name": s.get("name"), "similarity": s.get("similarity")} for s in d.get("shots") or []]
    cals = [{"kind": c.get("kind"), "file": c.get("file") or None, "method": (c.get("record") or {}).get("method"),
             "sha256": c.get("sha256"), **{k: v for k, v in (c.get("record") or {}).items() if k in ERROR_KEYS}}
            for c in getattr(session, "calibrations", [])]
    unused = [{"outcome": x.get("outcome"), "similarity": (x.get("details") or {}).get("similarity")}
              for x in getattr(session, "xray_registrations", [])]
    return {"registration": reg, "calibrations": cals, "xray_registrations_not_used": unused}


def format_setup_lines(setup: dict) -> list[str]:
    """Text lines for the report table (none when nothing was measured while running)."""
    lines = []
    reg = setup.get("registration")
    if reg:
        if reg["known"] and reg["method"] == "xray":
            lines.append(f"registration: xray from shots {', '.join(reg.get('shot_ids') or [])}, similarity "
                         f"{reg.get('similarity', float('nan')):.3f}, {reg.get('seconds', float('nan')):.1f} s "
                         f"(start: {reg.get('start')})")
        elif reg["known"]:
            fre = f", FRE {reg['fre_mm']:.3f} mm" if reg.get("fre_mm") is not None else ""
            lines.append(f"registration: {reg['method']}{fre}")
        else:
            lines.append(f"registration: {reg['method']}, not known ({reg.get('error', 'no result')})")
    unused = setup.get("xray_registrations_not_used") or []
    if unused:
        lines.append("registrations from X-rays not used: " + ", ".join(u["outcome"] for u in unused))
    for c in setup.get("calibrations", []):
        errs = ", ".join(f"{k} {v:g}" for k, v in c.items() if k in ERROR_KEYS and isinstance(v, (int, float)))
        lines.append(f"calibration in use: {c['kind']} ({c['method']}){': ' + errs if errs else ''}")
    return lines
