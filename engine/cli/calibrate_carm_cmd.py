"""``python main.py calibrate-carm --shots DIR --out SOURCE.yaml [--json] [--refine-k]``.

Finds ``T_C_Source`` (the X-ray source in the gantry-marker frame) from X-rays of the tracked
sphere phantom (``engine.calibration.carm``; folder format: ``engine.calibration.carm_shots``)
and writes SOURCE.yaml, which a config loads with ``carm: {calibration_file: SOURCE.yaml}``
(``engine.calibration.files``). The file is written only when the calibration succeeds.
Text output: the result and a per-shot table (px and mm at the isocentre; dropped and refused
shots with their reason); ``--json``: schema ``calibrate-carm/1``. The C-arm's SDD,
source-to-isocentre distance, detector size and model name come from the config's ``carm``.
"""

from __future__ import annotations

from engine.cli import int_at_least, output_file, print_json


def add_arguments(p) -> None:
    p.add_argument("--shots", required=True, metavar="DIR",
                   help="NN.png + NN.json ({T_S_Cali, T_S_C}) per shot and phantom.json "
                        "({K, spheres_mm, sphere_diameter_mm})")
    p.add_argument("--out", required=True, metavar="SOURCE.yaml", help="the calibration file to write")
    p.add_argument("--refine-k", action="store_true",
                   help="also fit the focal length and principal point (when the manual's K is not trusted)")
    p.add_argument("--min-shots", type=int_at_least(1), default=3, metavar="N",
                   help="fewest usable shots to accept (default 3; 9 recommended)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (schema calibrate-carm/1)")


def run(args) -> int:
    import numpy as np

    from engine.calibration.carm import CArmCalibrator, CArmOptions
    from engine.calibration.carm_shots import read_shots_folder
    from engine.calibration.files import base_record, write_calibration_file
    from engine.geometry import scale_intrinsics

    out = output_file(args.out)
    folder = read_shots_folder(args.shots)
    carm = args.cfg.carm
    opts = CArmOptions(refine_k=args.refine_k, min_shots=args.min_shots,
                       depth_mm=(0.15 * carm.sdd_mm, carm.sdd_mm))
    cal = CArmCalibrator(folder.phantom, folder.K, options=opts,
                         source_to_isocenter_mm=carm.source_to_isocenter_mm, fov=folder.fov)
    for name, img, T_S_Cali, T_S_C in folder.shots:
        cal.add_shot(name, img, T_S_Cali, T_S_C)
    res = cal.solve()
    h, w = res.image_shape
    values = {"T_C_Source": res.T_C_Source}
    if res.k_refined:
        values["K_detector"] = np.round(scale_intrinsics(res.K, carm.detector_px / w), 6)
    record = base_record(
        "calibrate-carm", carm_model=carm.name, shots_used=res.n_used, shots_total=len(res.shots),
        shots_not_used={s.name: s.reason for s in res.shots if not s.used},
        rms_px=round(res.rms_px, 4), rms_mm_iso=round(res.rms_mm_iso, 4),
        std_mm=round(res.std_mm, 4), std_deg=round(res.std_deg, 5), image_px=[int(w), int(h)],
        k_refined=res.k_refined, inputs_sha256=folder.sha256)
    write_calibration_file(out, "carm", values, record, what="C-arm source calibration",
                           command="calibrate-carm")
    if args.json:
        print_json({**res.to_json(), "out": str(out)})
    else:
        print(_table(res))
        print(f"wrote {out}")
    return 0


def _table(res) -> str:
    import numpy as np

    from engine.geometry import pose_distance

    lines = [f"C-arm source calibration: {res.n_used} of {len(res.shots)} shots used, RMS "
             f"{res.rms_px:.2f} px ({res.rms_mm_iso:.2f} mm at the isocentre)",
             f"T_C_Source (1-sigma {res.std_mm:.2f} mm, {res.std_deg:.3f} deg):"]
    lines += ["  " + "  ".join(f"{v:10.4f}" for v in row) for row in res.T_C_Source.matrix]
    if res.k_refined:
        K = np.asarray(res.K)
        lines.append(f"K refined: f {K[0, 0]:.2f} px, principal point ({K[0, 2]:.2f}, {K[1, 2]:.2f})")
    lines.append(f"{'shot':<8}{'used':<6}{'RMS px':>8}{'mm@iso':>8}  note")
    for s in res.shots:
        rms = "-" if s.rms_px is None else f"{s.rms_px:.2f}"
        mm = "-" if s.rms_mm_iso is None else f"{s.rms_mm_iso:.2f}"
        lines.append(f"{s.name:<8}{'yes' if s.used else 'no':<6}{rms:>8}{mm:>8}  {s.reason or ''}".rstrip())
    d, a = pose_distance(res.T_C_Source, res.per_shot_mean)
    lines.append(f"per-shot PnP averaged (the paper's method) differs by {d:.2f} mm, {a:.3f} deg")
    return "\n".join(lines)
