"""``python main.py phantom --out CT.nii.gz``: write the built-in pelvis phantom and its plans."""

from __future__ import annotations

import json
import sys

from engine.cli import UsageError


def add_arguments(p):
    p.add_argument("--out", required=True, metavar="CT.nii.gz",
                   help="output NIfTI; CT.plans.json, CT.<side>.mrk.json and the reference frame's "
                        "CT.marker.json (for register-markers) are written beside it")
    p.add_argument("--voxel", type=float, default=None, metavar="MM",
                   help="voxel size in mm (default: the config's ct.phantom_voxel_mm)")
    p.add_argument("--json", action="store_true", help="print the written paths as JSON")


def run(args) -> int:
    from pathlib import Path

    out = Path(args.out)
    if not out.name.endswith((".nii.gz", ".nii")):
        raise UsageError(f"--out must end with .nii.gz or .nii, got {out.name}")
    voxel = args.voxel if args.voxel is not None else args.cfg.ct.phantom_voxel_mm
    if not 0.5 <= voxel <= 4.0:           # NaN fails this too
        raise UsageError(f"--voxel must be within 0.5..4 mm, got {voxel}")
    from engine.ct.phantom import phantom_paths, write_phantom
    from engine.staged_files import OutputPathError, check_target

    try:
        for p in phantom_paths(out).values():       # all refused up front, before building
            check_target(p, "--out")
    except OutputPathError as exc:
        raise UsageError(str(exc)) from None
    try:
        paths = write_phantom(out, voxel_mm=voxel)
    except OSError as exc:
        raise UsageError(f"cannot write the phantom to {out.parent} ({exc.strerror or exc})") from None
    if args.json:
        json.dump({"schema": "phantom/1", "files": {k: str(v) for k, v in paths.items()}}, sys.stdout)
        sys.stdout.write("\n")
    else:
        for k, v in paths.items():
            print(f"{k:>8}: {v}")
    return 0
