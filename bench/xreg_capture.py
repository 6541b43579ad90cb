"""Capture range of 2D/3D registration: success rate over random starts, as a table.

    .venv/bin/python bench/xreg_capture.py [--ct phantom|pelvis] [--trials 50] [--max-mm 20]
        [--max-deg 15] [--px 384] [--seed 0] [--config FILE] [--json OUT.json]

Two shots (AP and a 25° inlet) of the CT from the independent projector in
``xreg_scene`` (not our DRR kernel), beam hardening, scatter, noise, gain, circular field of
view. Each trial starts from the truth moved by a random translation of uniform length in
[0, max-mm] and a rotation of uniform angle in [0, max-deg] about the anatomy's centre
(random directions), runs ``engine.registration_xray.register_xray`` in this process with
the config's ``registration_xray`` and ``threads.numba``, and scores the mean target error
at points 40-70 mm from the centre. Success: <= 2 mm. A *false accept* is a result the
trust checks accepted although it is > 2 mm off: the number that must stay 0.
Times are wall seconds per registration (CT already loaded); the machine may be shared.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import xreg_scene as xs  # noqa: E402

BINS = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, np.inf)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", choices=("phantom", "pelvis"), default="phantom")
    ap.add_argument("--voxel", type=float, default=1.0)
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--max-mm", type=float, default=20.0)
    ap.add_argument("--max-deg", type=float, default=15.0)
    ap.add_argument("--px", type=int, default=384)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", type=Path, default=xs.ROOT / "config" / "default.yaml")
    ap.add_argument("--json", type=Path, help="also write every trial here")
    a = ap.parse_args(argv)

    from engine.config import load_config
    from engine.geometry import pose_distance
    from engine.registration_xray import XrayShot, register_xray
    from engine.registration_xray.pose import anatomy_centre, target_error_mm, target_points

    cfg = load_config(a.config)
    rng = np.random.default_rng(a.seed)
    vol = xs.phantom_ct(a.voxel) if a.ct == "phantom" else xs.pelvis_ct(a.voxel)
    centre = anatomy_centre(vol, cfg.registration_xray.bone_threshold_hu)
    views = {"ap": xs.view_pose(centre, 0.0), "inlet": xs.view_pose(centre, 25.0)}
    t0 = time.perf_counter()
    shots = [XrayShot(n, img, K, T) for n, (img, K, T) in xs.make_shots(vol, views, a.px, rng).items()]
    print(f"# {a.ct} CT {vol.shape} at {a.voxel:g} mm; shots {a.px}² rendered independently "
          f"in {time.perf_counter() - t0:.0f} s; threads {cfg.threads.numba}", flush=True)
    pts = target_points(centre)
    T_true = xs.T_P_PRE_TRUE
    trials = []
    for i in range(a.trials):
        t, r = xs.random_offset(rng, a.max_mm, a.max_deg)
        start = xs.perturb(T_true, centre, t, r)
        e0 = target_error_mm(start, T_true, pts)
        t1 = time.perf_counter()
        res = register_xray(vol, shots, start, cfg.registration_xray, threads=cfg.threads.numba)
        sec = time.perf_counter() - t1
        e1 = target_error_mm(res.T_P_Pre, T_true, pts)
        _, rot = pose_distance(res.T_P_Pre, T_true)
        trials.append({"start_mm": e0, "start_t_mm": float(np.linalg.norm(t)),
                       "start_deg": float(np.linalg.norm(r)), "error_mm": e1, "error_deg": rot,
                       "accepted": res.accepted, "reasons": list(res.reasons),
                       "similarity": res.similarity, "seconds": sec})
        print(f"{i:3d} start {e0:5.1f} mm ({np.linalg.norm(t):4.1f} mm, {np.linalg.norm(r):4.1f}°) -> "
              f"{e1:6.2f} mm {rot:5.2f}° sim {res.similarity:.3f} "
              f"{'accepted' if res.accepted else 'refused'} {sec:5.1f} s", flush=True)
    print()
    print("| start error (mm) | trials | success ≤ 2 mm | refused | false accepts | median s |")
    print("|---|---|---|---|---|---|")
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        sel = [t for t in trials if lo <= t["start_mm"] < hi]
        if not sel:
            continue
        ok = sum(t["error_mm"] <= 2.0 for t in sel)
        ref = sum(not t["accepted"] for t in sel)
        fa = sum(t["accepted"] and t["error_mm"] > 2.0 for t in sel)
        name = f"{lo:g}–{hi:g}" if np.isfinite(hi) else f"≥ {lo:g}"
        print(f"| {name} | {len(sel)} | {ok}/{len(sel)} ({100 * ok / len(sel):.0f} %) | {ref} | {fa} | "
              f"{np.median([t['seconds'] for t in sel]):.1f} |")
    ok = sum(t["error_mm"] <= 2.0 for t in trials)
    fa = sum(t["accepted"] and t["error_mm"] > 2.0 for t in trials)
    good = [t for t in trials if t["error_mm"] <= 2.0]
    print(f"| all | {len(trials)} | {ok}/{len(trials)} ({100 * ok / len(trials):.0f} %) | "
          f"{sum(not t['accepted'] for t in trials)} | {fa} | "
          f"{np.median([t['seconds'] for t in trials]):.1f} |")
    if good:
        print(f"\nsuccesses: median error {np.median([t['error_mm'] for t in good]):.2f} mm, "
              f"{np.median([t['error_deg'] for t in good]):.2f}°; worst {max(t['error_mm'] for t in good):.2f} mm")
    if a.json:
        a.json.write_text(json.dumps({"ct": a.ct, "px": a.px, "trials": trials}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
