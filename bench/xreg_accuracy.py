"""register-xray's numbers as a user gets them: accuracy and the whole command's wall time.

    .venv/bin/python bench/xreg_accuracy.py [--ct phantom pelvis] [--starts 5] [--start-mm 14]
        [--threads 2 1] [--px 512] [--keep DIR]

For each CT (the built-in phantom at 1 mm as the "real CT" stand-in; the real mean pelvis
voxelised from ../shared/data/pelvis when present) a scene is written by ``xreg_scene``: the
CT as NIfTI, an AP and a 25° inlet shot from the independent ray-sum (not our DRR kernel),
and for each start a REG.yaml whose mean target error (points 40-70 mm from the anatomy's
centre) is ``--start-mm``. Then ``python main.py register-xray ... --json --threads N`` runs
as a subprocess under ``/usr/bin/time``; its REG.yaml is scored against the truth. Wall time
is the whole command (interpreter start, CT load, registration). The machine may be shared
with other work: the load average is printed beside each run.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import xreg_scene as xs  # noqa: E402


def write_scene(ct: str, folder: Path, px: int, seed: int):
    from engine.ct.io import save_nifti
    from engine.registration_xray.pose import anatomy_centre

    vol = xs.phantom_ct(1.0) if ct == "phantom" else xs.pelvis_ct(1.0)
    centre = anatomy_centre(vol)
    folder.mkdir(parents=True, exist_ok=True)
    save_nifti(vol, folder / "ct.nii.gz")
    rng = np.random.default_rng(seed)
    views = {"01": xs.view_pose(centre, 0.0), "02": xs.view_pose(centre, 25.0)}
    for name, (img, K, T) in xs.make_shots(vol, views, px, rng).items():
        xs.write_shot(folder / "shots", name, img, K, T)
    return centre


def main(argv=None) -> int:
    from engine.geometry import pose_distance
    from engine.registration_file import read_registration
    from engine.registration_xray.pose import target_error_mm, target_points

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", nargs="+", choices=("phantom", "pelvis"), default=["phantom", "pelvis"])
    ap.add_argument("--starts", type=int, default=5)
    ap.add_argument("--start-mm", type=float, default=14.0)
    ap.add_argument("--threads", type=int, nargs="+", default=[2, 1])
    ap.add_argument("--px", type=int, default=512)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", type=Path, help="write the scenes here and keep them")
    a = ap.parse_args(argv)
    root = a.keep or Path(tempfile.mkdtemp(prefix="xreg-acc-"))
    rows = []
    for ct in a.ct:
        if ct == "pelvis" and not (xs.MEAN_PELVIS / "pelvis_mean.stl").is_file():
            print(f"# pelvis: {xs.MEAN_PELVIS} not found, skipped")
            continue
        d = root / ct
        centre = write_scene(ct, d, a.px, a.seed)
        pts = target_points(centre)
        rng = np.random.default_rng(a.seed + 1)
        for k in range(a.starts):
            start = xs.start_with_error(xs.T_P_PRE_TRUE, centre, a.start_mm, rng)
            xs.write_reg(d / f"init{k}.yaml", start)
            for th in a.threads:
                out = d / f"reg{k}-{th}.yaml"
                cmd = ["/usr/bin/time", "-f", "TIME %e %U %S", sys.executable, str(xs.ROOT / "main.py"),
                       "register-xray", "--ct", str(d / "ct.nii.gz"), "--shots", str(d / "shots"),
                       "--init", str(d / f"init{k}.yaml"), "--out", str(out), "--json",
                       "--threads", str(th)]
                load = os.getloadavg()[0]
                r = subprocess.run(cmd, capture_output=True, text=True)
                wall, user, sys_s = map(float, re.findall(r"TIME (\S+) (\S+) (\S+)", r.stderr)[-1])
                doc = json.loads(r.stdout) if r.stdout.strip() else {}
                if r.returncode == 0:
                    T = read_registration(out)
                    err, (_, rot) = target_error_mm(T, xs.T_P_PRE_TRUE, pts), pose_distance(T, xs.T_P_PRE_TRUE)
                else:
                    err, rot = float("nan"), float("nan")
                rows.append((ct, k, th, target_error_mm(start, xs.T_P_PRE_TRUE, pts), err, rot,
                             wall, user + sys_s, doc.get("seconds", float("nan")), load, r.returncode))
                print(f"{ct:8s} start {k} threads {th}: {rows[-1][3]:.1f} mm -> {err:.2f} mm {rot:.2f}° "
                      f"wall {wall:.1f} s (cpu {user + sys_s:.1f} s, registration {rows[-1][8]:.1f} s) "
                      f"load {load:.1f} rc {r.returncode}", flush=True)
    print("\n| CT | threads | runs | start mm | error mm (median / max) | rotation ° (max) | wall s (median / max) | registration s (median) |")
    print("|---|---|---|---|---|---|---|---|")
    for ct in a.ct:
        for th in a.threads:
            sel = [r for r in rows if r[0] == ct and r[2] == th]
            if not sel:
                continue
            e = np.array([r[4] for r in sel])
            print(f"| {ct} | {th} | {len(sel)} | {np.mean([r[3] for r in sel]):.1f} | "
                  f"{np.nanmedian(e):.2f} / {np.nanmax(e):.2f} | {np.nanmax([r[5] for r in sel]):.2f} | "
                  f"{np.median([r[6] for r in sel]):.1f} / {max(r[6] for r in sel):.1f} | "
                  f"{np.median([r[8] for r in sel]):.1f} |")
    print(f"\nscenes in {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
