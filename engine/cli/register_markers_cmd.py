"""``python main.py register-markers --ct CT --marker MARKER.json --out REG.yaml [--json]``.

The patient reference frame was on the patient during the CT, so its spheres are in it
(DESIGN.md "CLI contract"): they are found (``engine.calibration.ct_spheres``), matched to
MARKER.json's geometry (``{"spheres_mm": [[x, y, z], ...] (frame P), "sphere_diameter_mm": d}``)
without a given order and fitted rigidly (``engine.calibration.registration``). Writes REG.yaml
(``registration: {state: known, T_P_Pre, record}``), loaded by ``registration: {file: REG.yaml}``.
``--json``: schema ``register/1`` (method ``markers``, ``T_P_Pre``, ``fre_mm``, per sphere its CT
position, marker index and residual). Refusals (exit 2, one line): fewer than 3 spheres found,
no or an ambiguous match, a symmetric marker geometry.
"""

from __future__ import annotations

from engine.cli import UsageError, output_file, print_json


def add_arguments(p) -> None:
    p.add_argument("--ct", required=True, metavar="CT", help="CT file (.nii, .nii.gz, .nrrd) or DICOM folder")
    p.add_argument("--marker", required=True, metavar="MARKER.json",
                   help='{"spheres_mm": [[x, y, z], ...] (patient-marker frame), "sphere_diameter_mm": d}')
    p.add_argument("--out", required=True, metavar="REG.yaml", help="the registration file to write")
    p.add_argument("--threshold-hu", type=float, default=1000.0, metavar="HU",
                   help="the spheres are brighter than this (default 1000)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (schema register/1)")


def run(args) -> int:
    import hashlib
    import sys
    from pathlib import Path

    import numpy as np

    from engine.calibration.files import base_record, write_calibration_file
    from engine.calibration.registration import register_markers
    from engine.ct.io import load_ct

    out = output_file(args.out)
    if not np.isfinite(args.threshold_hu):
        raise UsageError(f"--threshold-hu must be a number, got {args.threshold_hu}")
    from engine.calibration import read_json

    mp = Path(args.marker)
    marker = read_json(mp)
    volume = load_ct(args.ct, nrrd_space=args.cfg.ct.nrrd_space)
    reg = register_markers(volume, marker, threshold_hu=args.threshold_hu)
    record = base_record("markers", fre_mm=round(reg.fre_mm, 4), spheres=len(reg.partner),
                         warnings=list(reg.warnings), ct_sha256=volume.content_hash(),
                         marker_sha256=hashlib.sha256(mp.read_bytes()).hexdigest())
    write_calibration_file(out, "registration", {"state": "known", "T_P_Pre": reg.T_P_Pre}, record,
                           what="CT-to-patient registration", command="register-markers")
    if args.json:
        print_json({**reg.to_json(), "out": str(out)})
    else:
        print(f"registered from {len(reg.partner)} spheres: FRE {reg.fre_mm:.3f} mm")
        for row in reg.to_json()["spheres"]:
            print(f"  marker sphere {row['marker_index']}: CT {row['ct_mm']} mm, residual "
                  f"{row['residual_mm']:.3f} mm")
        for w in reg.warnings:
            sys.stderr.write(f"warning: {w}\n")
        print(f"wrote {out}")
    return 0
