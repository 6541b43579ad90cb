"""How far the autopilot's set-up measurements are from the simulated OR's truth.

- C-arm: the calibrated ``T_C_Source`` against the device's true one
  (``SimOR.true_T_C_Source``): pose distance, and the reprojection error at the isocentre on
  the detector (the unit of ``xray.calibration_error_mm``, the simulated OR's error of the
  nominal ``T_C_Source`` it started from), also in mm at the isocentre (÷ magnification).
- Cannula: tip distance and axis angle against the tool as built.
- Registration: target error (the largest over points spread along both S2AI plans), the
  rotation error, against the patient marker's true registration.
Pure; any thread.
"""

from __future__ import annotations

import numpy as np

from engine.geometry import RigidTransform, pose_distance
from engine.tracking.calibration_error import isocenter_reprojection_error_mm


def _r(v: float, digits: int = 4) -> float:
    return round(float(v), digits)


def carm_truth(sim, T_C_Source: RigidTransform, carm, configured_error_mm: float) -> dict:
    """The calibrated and the nominal (configured) ``T_C_Source`` against the truth;
    ``configured_error_mm``: ``xray.calibration_error_mm`` (the nominal's, by construction)."""
    true = sim.true_T_C_Source()
    mag = carm.sdd_mm / carm.source_to_isocenter_mm

    def errors(T: RigidTransform) -> dict:
        mm, deg = pose_distance(T, true)
        det = isocenter_reprojection_error_mm(T.inverse() @ true, carm.sdd_mm, carm.source_to_isocenter_mm)
        return {"distance_mm": _r(mm), "angle_deg": _r(deg, 5), "reprojection_detector_mm": _r(det),
                "reprojection_mm_iso": _r(det / mag)}

    return {"calibrated": errors(T_C_Source), "nominal": errors(sim.T_C_Source),
            "configured_calibration_error_mm": float(configured_error_mm)}


def tool_truth(sim, tip_mm, n_tool) -> dict:
    """Tip distance (mm) and axis angle (deg) of the calibration from the tool as built."""
    tip_err = float(np.linalg.norm(np.asarray(tip_mm, float) - sim.tool_tip))
    n = np.asarray(n_tool, float) / np.linalg.norm(n_tool)
    axis = sim.tool_axis / np.linalg.norm(sim.tool_axis)
    return {"tip_error_mm": _r(tip_err), "axis_error_deg": _r(np.degrees(np.arccos(np.clip(n @ axis, -1, 1))), 5)}


def corridor_points(plans) -> np.ndarray:
    """21 points along each S2AI plan, entry to target (CT mm)."""
    pts = [np.asarray(p["entry"], float) + np.linspace(0.0, 1.0, 21)[:, None]
           * (np.asarray(p["target"], float) - np.asarray(p["entry"], float)) for p in plans.values()]
    return np.concatenate(pts) if pts else np.zeros((0, 3))


def registration_truth(sim, T_P_Pre: RigidTransform, plans) -> dict:
    """Target error at the S2AI corridors (max, mm) and rotation error (deg) of ``T_P_Pre``."""
    true = sim.T_P_Pre_true
    pts = corridor_points(plans or {})
    tre = float(np.linalg.norm(T_P_Pre @ pts - true @ pts, axis=1).max()) if len(pts) else None
    mm, deg = pose_distance(T_P_Pre, true)
    return {"corridor_tre_max_mm": None if tre is None else _r(tre), "distance_mm": _r(mm), "angle_deg": _r(deg, 5)}


def format_setup(setup: dict) -> str:
    """Three lines: each set-up measurement's own errors, then its errors against the truth."""
    c, t, r = setup["carm"], setup["tool"], setup["registration"]
    ct, tt, rt = c["truth"], t["truth"], r["truth"]
    reg = (f"  registration ({r['method']}, {r['made']}): FRE {r['fre_mm']:.3f} mm; vs truth "
           f"{rt['corridor_tre_max_mm']:.3f} mm at the S2AI corridors, {rt['angle_deg']:.4f} deg" if rt else
           f"  registration: {r['made']}")
    return "\n".join([
        f"set-up (simulated OR): C-arm {c['shots_used']} of {c['exposures']} calibration shots, reprojection "
        f"{c['rms_px']:.2f} px / {c['rms_mm_iso']:.3f} mm at the isocentre; vs truth {ct['calibrated']['distance_mm']:.2f} mm "
        f"/ {ct['calibrated']['angle_deg']:.3f} deg, {ct['calibrated']['reprojection_detector_mm']:.2f} mm on the "
        f"detector at the isocentre (the configured T_C_Source: {ct['nominal']['reprojection_detector_mm']:.2f} mm)",
        f"  cannula: pivot RMS {t['pivot_rms_mm']:.2f} mm ({t['pivot_poses']} poses, {t['pivot_spread_deg']:.0f} deg), "
        f"spin {t['spin_rms_deg']:.3f} deg, divot check {t['check_error_mm']:.2f} mm; vs truth tip "
        f"{tt['tip_error_mm']:.2f} mm, axis {tt['axis_error_deg']:.3f} deg", reg]) + "\n"


def format_xray_registration(d: dict) -> str:
    """One line: the registration from X-rays the autopilot accepted (or not), vs the truth."""
    head = (f"registration from X-rays ({', '.join(d['shot_ids'])}; {d['start_text']}): "
            f"{'accepted' if d['accepted'] else 'not accepted'}, similarity {d['similarity']}, {d['seconds']} s")
    t = d.get("truth")
    if not t:
        return head + f" ({d['message']})\n"
    s, r = t["start"], t["result"]
    return (head + f"; vs truth {r['target_error_mm']:.2f} mm at the anatomy (40-70 mm), {r['angle_deg']:.3f} deg, "
            f"{r['corridor_tre_max_mm']:.2f} mm max at the S2AI corridors (start: {s['target_error_mm']:.1f} mm, "
            f"{s['angle_deg']:.1f} deg)\n")
