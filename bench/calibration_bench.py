"""Benchmark: the accuracy of the three set-up measurements on held-out synthetic cases.

    .venv/bin/python bench/calibration_bench.py [--trials 20] [--image-px 768] [--json OUT.json]

- **C-arm** (issue 10: noise-free within 0.5 mm / 0.2 deg; with 0.15 mm / 0.05 deg tracker
  noise and image noise within 1.5 mm / 0.5 deg): 9 shots per trial, rendered analytically
  (``engine.calibration.synthetic``), 8/16 bit and both polarities in turn. Compared: the
  default fit (bundle adjustment over tracker noise), the fit that takes the tracked poses as
  exact (T_C_Source alone), and the paper's per-shot PnP averaged. Also a trial with K's
  focal length 2 % wrong, without and with ``refine_k``. The reprojection error is given in
  px, mm on the detector and mm at the isocentre, beside the paper's 1.74 mm.
- **Pivot** (tip within 0.5 mm at 0.25 mm tracker noise over 100 poses), also with 0.1 deg of
  rotation noise per pose (a 250 mm lever turns it into 0.44 mm at the tip).
- **CT markers** (target error at the S2AI corridor <= 0.5 mm and <= 0.25 deg on a CT with
  0.8 x 0.8 x 1.5 mm voxels and 20 HU noise): the frame at a random pose near its default
  place, TRE at 21 points along each ground-truth corridor of the phantom.

Seeds start at 1000 (tests use lower ones). Exit 1 when a bound is missed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from engine.calibration.carm import CalibrationPhantom, CArmCalibrator, CArmOptions  # noqa: E402
from engine.calibration.synthetic import ShotStyle, make_calibration  # noqa: E402
from engine.geometry import RigidTransform, pose_distance, rotation_about  # noqa: E402

STYLES = [ShotStyle(bits=16, polarity="bright"), ShotStyle(bits=8, polarity="dark"),
          ShotStyle(bits=16, polarity="dark"), ShotStyle(bits=8, polarity="bright")]


def _stats(errs) -> dict:
    e = np.asarray(errs)
    return {"rms": float(np.sqrt(np.mean(e ** 2))), "max": float(e.max()), "median": float(np.median(e))}


def carm_trials(n: int, px: int, noisy: bool) -> dict:
    out = {k: {"mm": [], "deg": []} for k in ("bundle", "exact_poses", "per_shot_mean")}
    rms_px, used, seconds = [], [], []
    for i in range(n):
        style = STYLES[i % len(STYLES)]
        if not noisy:
            style = ShotStyle(photons=0, bits=16, polarity=style.polarity)
        cal = make_calibration(9, image_px=px, seed=1000 + i, style=style,
                               noise_mm=0.15 if noisy else 0.0, noise_deg=0.05 if noisy else 0.0)
        phantom = CalibrationPhantom(cal.spheres_mm, cal.sphere_diameter_mm)
        t0 = time.perf_counter()
        c = CArmCalibrator(phantom, cal.K)
        for name, img, a, b in cal.shots:
            c.add_shot(name, img, a, b)
        res = c.solve()
        seconds.append(time.perf_counter() - t0)
        exact = CArmCalibrator(phantom, cal.K, options=CArmOptions(tracker_noise_mm=0, tracker_noise_deg=0))
        for name, img, a, b in cal.shots:
            exact.add_shot(name, img, a, b)
        res_exact = exact.solve()
        for key, T in (("bundle", res.T_C_Source), ("exact_poses", res_exact.T_C_Source),
                       ("per_shot_mean", res.per_shot_mean)):
            d_mm, d_deg = pose_distance(T, cal.T_C_Source)
            out[key]["mm"].append(d_mm)
            out[key]["deg"].append(d_deg)
        rms_px.append(res.rms_px)
        used.append(res.n_used)
        f = cal.K[0, 0]
    summary = {k: {"mm": _stats(v["mm"]), "deg": _stats(v["deg"])} for k, v in out.items()}
    det_mm_per_px = 1020.0 / f                                      # SDD / f: detector pitch
    summary["reprojection"] = {"rms_px": _stats(rms_px), "rms_mm_detector": _stats(np.array(rms_px) * det_mm_per_px),
                               "rms_mm_iso": _stats(np.array(rms_px) * 600.0 / f)}
    summary["shots_used_min"] = int(min(used))
    summary["seconds_per_calibration"] = float(np.median(seconds))
    return summary


def refine_k_trial(px: int) -> dict:
    cal = make_calibration(9, image_px=px, seed=1500, noise_mm=0.15, noise_deg=0.05)
    K_wrong = cal.K.copy()
    K_wrong[0, 0] *= 1.02
    K_wrong[1, 1] *= 1.02
    out = {}
    for refine in (False, True):
        c = CArmCalibrator(CalibrationPhantom(cal.spheres_mm, cal.sphere_diameter_mm), K_wrong,
                           options=CArmOptions(refine_k=refine))
        for name, img, a, b in cal.shots:
            c.add_shot(name, img, a, b)
        r = c.solve()
        d_mm, d_deg = pose_distance(r.T_C_Source, cal.T_C_Source)
        out["refined" if refine else "fixed"] = {"mm": d_mm, "deg": d_deg, "rms_px": r.rms_px,
                                                 "f_error_pct": 100 * (r.K[0, 0] / cal.K[0, 0] - 1)}
    return out


def pivot_trials(n: int, noise_deg: float) -> dict:
    from engine.calibration.pivot import pivot_calibration
    from engine.calibration.synthetic_tool import TIP_MM, pivot_poses

    errs, rms = [], []
    for i in range(n):
        r = pivot_calibration(pivot_poses(100, noise_mm=0.25, noise_deg=noise_deg, seed=1000 + i))
        errs.append(float(np.linalg.norm(r.tip_mm - TIP_MM)))
        rms.append(r.rms_mm)
    return {"tip_error_mm": _stats(errs), "rms_mm": _stats(rms)}


def registration_trials(n: int) -> dict:
    from engine.calibration.marker_ct import PATIENT_MARKER, add_reference_frame, default_frame_pose
    from engine.calibration.registration import register_markers
    from engine.ct.phantom import ground_truth_plans
    from engine.ct.phantom_build import bone_sdf
    from engine.ct.volume import Volume

    sp = np.array([0.8, 0.8, 1.5])
    lo, hi = np.array([-10.0, 40.0, 10.0]), np.array([140.0, 165.0, 135.0])
    shape = tuple(int(v) for v in np.round((hi - lo) / sp) + 1)
    aff = np.diag([*sp, 1.0])
    aff[:3, 3] = lo
    pts = np.stack(np.meshgrid(*[lo[a] + sp[a] * np.arange(shape[a]) for a in range(3)], indexing="ij"), -1)
    base = np.where(pts[..., 1] < 100.0, 40.0, -1000.0).astype(np.float32)   # tissue under the skin
    near = pts[..., 1] < 70.0
    d = np.full(shape, 10.0, np.float32)
    d[near] = bone_sdf(pts[near])
    base[d < 0] = 290.0
    base[(d < 0) & (d > -2.0)] = 1400.0                                        # the iliac crest
    corridor = []
    for plan in ground_truth_plans().values():
        e, t = np.array(plan["entry"]), np.array(plan["target"])
        corridor.append(e + np.linspace(0.0, 1.0, 21)[:, None] * (t - e))
    corridor = np.concatenate(corridor)
    rng = np.random.default_rng(1000)
    tre, rot, fre, seconds = [], [], [], []
    for _ in range(n):
        turn = rotation_about(rng.standard_normal(3), float(rng.uniform(0, 15)))
        T0 = default_frame_pose()
        hub = T0 @ np.mean(PATIENT_MARKER["spheres_mm"], axis=0)
        T = RigidTransform.from_rt(turn, hub - turn @ hub + rng.uniform(-5, 5, 3)) @ T0
        vol = add_reference_frame(Volume(base, aff), T)
        noisy = Volume(np.rint(vol.hu + rng.normal(0.0, 20.0, shape)).astype(np.int16), aff)
        t0 = time.perf_counter()
        reg = register_markers(noisy, PATIENT_MARKER)
        seconds.append(time.perf_counter() - t0)
        truth = T.inverse()
        tre.append(float(np.linalg.norm(reg.T_P_Pre @ corridor - truth @ corridor, axis=1).max()))
        rot.append(pose_distance(reg.T_P_Pre, truth)[1])
        fre.append(reg.fre_mm)
    return {"tre_max_mm": _stats(tre), "rotation_deg": _stats(rot), "fre_mm": _stats(fre),
            "voxel_mm": sp.tolist(), "noise_hu": 20.0, "seconds_per_registration": float(np.median(seconds))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="accuracy of calibrate-carm, calibrate-pivot, register-markers")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--image-px", type=int, default=768, help="shot size (the demo's xray.image_px)")
    ap.add_argument("--json", type=Path, help="also write the numbers here")
    a = ap.parse_args(argv)
    t0 = time.monotonic()
    res = {"carm_noise_free": carm_trials(a.trials, a.image_px, noisy=False),
           "carm_noisy": carm_trials(a.trials, a.image_px, noisy=True),
           "carm_refine_k": refine_k_trial(a.image_px),
           "pivot_0.25mm": pivot_trials(5 * a.trials, 0.0),
           "pivot_0.25mm_0.1deg": pivot_trials(5 * a.trials, 0.1),
           "registration": registration_trials(max(3, a.trials // 2))}
    res["seconds"] = time.monotonic() - t0
    ok = [res["carm_noise_free"]["bundle"]["mm"]["max"] <= 0.5, res["carm_noise_free"]["bundle"]["deg"]["max"] <= 0.2,
          res["carm_noisy"]["bundle"]["mm"]["max"] <= 1.5, res["carm_noisy"]["bundle"]["deg"]["max"] <= 0.5,
          res["pivot_0.25mm"]["tip_error_mm"]["max"] <= 0.5,
          res["registration"]["tre_max_mm"]["max"] <= 0.5, res["registration"]["rotation_deg"]["max"] <= 0.25]
    res["all_bounds_met"] = all(ok)
    print(_report(res, a))
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    return 0 if all(ok) else 1


def _report(r: dict, a) -> str:
    lines = [f"calibration bench: {a.trials} C-arm trials of 9 shots at {a.image_px} px; seeds from 1000"]
    for key, title, bound in (("carm_noise_free", "C-arm, noise-free", "0.5 mm / 0.2 deg"),
                              ("carm_noisy", "C-arm, 0.15 mm / 0.05 deg tracker + image noise", "1.5 mm / 0.5 deg")):
        c = r[key]
        lines.append(f"{title} (bound {bound}; error of T_C_Source: RMS / max):")
        for m, name in (("bundle", "default fit (bundle adj.)"), ("exact_poses", "tracked poses taken exact"),
                        ("per_shot_mean", "paper: per-shot PnP mean")):
            lines.append(f"  {name:<28} {c[m]['mm']['rms']:.3f} / {c[m]['mm']['max']:.3f} mm   "
                         f"{c[m]['deg']['rms']:.4f} / {c[m]['deg']['max']:.4f} deg")
        rp = c["reprojection"]
        lines.append(f"  reprojection RMS {rp['rms_px']['median']:.3f} px = {rp['rms_mm_detector']['median']:.3f} mm "
                     f"on the detector = {rp['rms_mm_iso']['median']:.3f} mm at the isocentre (median of trials; "
                     f"paper: 1.74 mm); fewest shots used {c['shots_used_min']}; "
                     f"{c['seconds_per_calibration']:.1f} s per calibration")
    k = r["carm_refine_k"]
    lines.append(f"C-arm with f 2 % wrong: fixed K {k['fixed']['mm']:.2f} mm (RMS {k['fixed']['rms_px']:.2f} px); "
                 f"--refine-k {k['refined']['mm']:.2f} mm, f error {k['refined']['f_error_pct']:+.2f} %")
    for key, title in (("pivot_0.25mm", "pivot, 100 poses, 0.25 mm noise (bound 0.5 mm)"),
                       ("pivot_0.25mm_0.1deg", "pivot, 100 poses, 0.25 mm + 0.1 deg noise")):
        p = r[key]
        lines.append(f"{title}: tip error RMS {p['tip_error_mm']['rms']:.3f}, max {p['tip_error_mm']['max']:.3f} mm; "
                     f"pivot RMS {p['rms_mm']['median']:.3f} mm")
    g = r["registration"]
    lines.append(f"CT markers, 0.8x0.8x1.5 mm, 20 HU (bound 0.5 mm / 0.25 deg): corridor TRE max "
                 f"{g['tre_max_mm']['max']:.3f} mm (median {g['tre_max_mm']['median']:.3f}), rotation "
                 f"{g['rotation_deg']['max']:.4f} deg, FRE {g['fre_mm']['median']:.3f} mm; "
                 f"{g['seconds_per_registration']:.1f} s each")
    lines.append(f"all bounds met: {r['all_bounds_met']} ({r['seconds']:.0f} s; the machine is shared)")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
