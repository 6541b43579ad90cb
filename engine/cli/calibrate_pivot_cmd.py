"""``python main.py calibrate-pivot --poses POSES.json --out TOOL.yaml [--json]``.

POSES.json: ``{"T_S_T": [4x4, ...]}`` (pivoting in a divot) and optionally ``"spin":
[4x4, ...]`` (turning about the shaft, tip in the divot: gives the axis ``n_tool``) and
``"check": {"divot_mm": [x, y, z], "T_S_T": [4x4, ...], "T_S_Ref": [4x4, ...] or 4x4}`` (the
tip touching a second divot of known position: in the tracker frame S, or in a reference
marker's frame when ``T_S_Ref`` gives that marker's poses). Writes TOOL.yaml (``tool: {tip_mm,
n_tool (with spin), record}``), which a config loads with ``tool: {calibration_file:
TOOL.yaml}``; without spin data the configured ``n_tool`` stays. ``--json``: schema
``calibrate-pivot/1``. Refusals (exit 2, one line): too few poses, too little rotation (the
spread measured and the 15 deg needed), rotation about one axis only.
"""

from __future__ import annotations

from engine.cli import UsageError, output_file, print_json


def add_arguments(p) -> None:
    p.add_argument("--poses", required=True, metavar="POSES.json",
                   help='{"T_S_T": [4x4, ...], "spin": [...] (optional), "check": {...} (optional)}')
    p.add_argument("--out", required=True, metavar="TOOL.yaml", help="the calibration file to write")
    p.add_argument("--min-spread", type=float, default=15.0, metavar="DEG",
                   help="least orientation spread accepted (default 15, SlicerIGT's)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (schema calibrate-pivot/1)")


def _load(path) -> dict:
    from engine.calibration import read_json

    data = read_json(path)
    if "T_S_T" not in data:
        raise UsageError(f'{path}: must be a JSON object with "T_S_T": [4x4, ...]')
    unknown = set(data) - {"T_S_T", "spin", "check"}
    if unknown:
        raise UsageError(f"{path}: unknown key(s) {', '.join(sorted(unknown))} (T_S_T, spin, check)")
    return data


def run(args) -> int:
    import numpy as np

    from engine.calibration import CalibrationError
    from engine.calibration.files import base_record, write_calibration_file
    from engine.calibration.pivot import PivotCalibrator, poses_from_json

    out = output_file(args.out)
    if not (np.isfinite(args.min_spread) and 0 <= args.min_spread <= 180):
        raise UsageError(f"--min-spread must be 0..180 deg, got {args.min_spread}")
    data = _load(args.poses)
    cal = PivotCalibrator(min_spread_deg=args.min_spread)
    for T in poses_from_json(data["T_S_T"], "T_S_T"):
        cal.add_pivot_pose(T)
    for T in poses_from_json(data.get("spin", []), "spin"):
        cal.add_spin_pose(T)
    divot = None
    if "check" in data:
        chk = data["check"]
        if not isinstance(chk, dict) or "divot_mm" not in chk or "T_S_T" not in chk:
            raise UsageError(f'{args.poses}: check must be {{"divot_mm": [x, y, z], "T_S_T": [...]}}')
        divot = np.asarray(chk["divot_mm"], dtype=np.float64) if _vec3(chk["divot_mm"]) else None
        if divot is None:
            raise UsageError(f"{args.poses}: check.divot_mm must be three numbers")
        refs = chk.get("T_S_Ref")
        if isinstance(refs, list) and refs and isinstance(refs[0], list) and refs[0] \
                and not isinstance(refs[0][0], list):
            refs = [refs]                                # one 4x4 for every sample
        tools = poses_from_json(chk["T_S_T"], "check.T_S_T")
        refs = poses_from_json(refs, "check.T_S_Ref") if refs is not None else [None] * len(tools)
        if len(refs) == 1 and len(tools) > 1:
            refs = refs * len(tools)
        if len(refs) != len(tools):
            raise CalibrationError("check", f"{len(refs)} reference poses for {len(tools)} tool poses")
        for T, R in zip(tools, refs):
            cal.add_check_pose(T, R)
    piv = cal.pivot()
    spin = cal.spin() if cal.spin_poses else None
    check = cal.check(divot) if divot is not None else None
    out_json = {"schema": "calibrate-pivot/1", "tip_mm": _r(piv.tip_mm), "pivot_mm": _r(piv.pivot_mm),
                "rms_mm": round(piv.rms_mm, 4), "poses": len(piv.used), "used": int(piv.used.sum()),
                "dropped": piv.n_dropped, "spread_deg": round(piv.spread_deg, 2)}
    values = {"tip_mm": piv.tip_mm}
    if spin is not None:
        values["n_tool"] = spin.n_tool
        out_json["n_tool"] = _r(spin.n_tool, 6)
        out_json["spin"] = {"poses": len(cal.spin_poses), "rms_deg": round(spin.rms_deg, 4),
                            "spread_deg": round(spin.spread_deg, 2),
                            "tip_motion_mm": round(spin.tip_motion_mm, 4)}
    if check is not None:
        out_json["check"] = {"error_mm": round(check.error_mm, 4), "spread_mm": round(check.spread_mm, 4),
                             "max_mm": round(check.max_mm, 4), "samples": check.n, "frame": check.frame}
    facts = {k: out_json[k] for k in ("rms_mm", "poses", "used", "dropped", "spread_deg")}
    facts.update({k: out_json[k] for k in ("spin", "check") if k in out_json})
    record = base_record("pivot+spin" if spin is not None else "pivot", pivot_mm=out_json["pivot_mm"], **facts)
    write_calibration_file(out, "tool", values, record, what="Cannula pivot calibration",
                           command="calibrate-pivot")
    if args.json:
        print_json({**out_json, "out": str(out)})
    else:
        print(_text(out_json))
        print(f"wrote {out}")
    return 0


def _vec3(v) -> bool:
    import numpy as np

    return isinstance(v, list) and len(v) == 3 and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) for x in v) and bool(np.all(np.isfinite(v)))


def _r(v, nd: int = 4) -> list[float]:
    return [round(float(x), nd) for x in v]


def _text(j: dict) -> str:
    lines = [f"pivot: tip {j['tip_mm']} mm (tool frame), pivot point {j['pivot_mm']} mm (tracker), "
             f"RMS {j['rms_mm']:.3f} mm over {j['used']} of {j['poses']} poses "
             f"({j['dropped']} dropped as outliers), spread {j['spread_deg']:.1f} deg"]
    if "spin" in j:
        s = j["spin"]
        lines.append(f"spin: n_tool {j['n_tool']} (tip toward the drilling side), shaft wobble RMS "
                     f"{s['rms_deg']:.3f} deg, tip motion RMS {s['tip_motion_mm']:.3f} mm over {s['poses']} "
                     f"poses, spread {s['spread_deg']:.1f} deg")
    else:
        lines.append("spin: not given (n_tool stays as configured)")
    if "check" in j:
        c = j["check"]
        lines.append(f"check: tip {c['error_mm']:.2f} mm from the divot ({c['frame']} frame; sample spread "
                     f"{c['spread_mm']:.2f} mm, worst {c['max_mm']:.2f} mm, {c['samples']} samples)")
    else:
        lines.append("check: not given - a low pivot RMS alone does not prove the tip; touch a known divot")
    return "\n".join(lines)
