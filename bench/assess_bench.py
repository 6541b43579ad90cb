"""Bench of the safe-screw-diameter assessment (issue 12's numbers). Not run in CI.

    .venv/bin/python bench/assess_bench.py [--threads 2] [--json] [--skip-cli]

1. accuracy: the analytic bone tubes of tests/engine/test_assessment.py at 0.5 mm voxels
   (partial volume, hard-edged, anisotropic 0.5 x 0.6 x 1.25 mm): measured vs true diameter;
2. a 512 x 512 x 300 CT (the 1 mm phantom resampled to 0.78 x 0.78 x 1.0 mm; kept in
   bench/out/): distance-map build (wall, CPU, stages, peak memory), cache write, cached
   load + query, and `main.py assess` end to end (NIfTI load included), cold and cached;
3. live: queries per second of `Assessor.assess_from_tip` (entry search + 60 and 90 mm
   screws) at poses around the plan, and the sampler alone for ~300 points: the numba
   kernel vs scipy `map_coordinates`;
4. the automatic plan on the 1 mm phantom, both sides, vs the designed corridor clearance.
Times are wall clock on whatever else the machine is doing: say so when quoting them.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
OUT = ROOT / "bench" / "out"

from engine.assessment import (Assessor, MaskParams, build_distance_map,  # noqa: E402
                               load_or_build)
from engine.assessment import kernels as K  # noqa: E402
from engine.ct.volume import Volume  # noqa: E402


def _tests_module():
    spec = importlib.util.spec_from_file_location("test_assessment", ROOT / "tests" / "engine" / "test_assessment.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def accuracy(threads: int) -> list[dict]:
    t = _tests_module()
    R, AX, perp = t.R, t.AXIS, t.perpendicular(t.AXIS)
    rows = []
    th = np.radians(3.0)
    m = np.cos(th) * AX + np.sin(th) * perp
    cases = {"centred": (-t.HALF * AX, AX, {60: 2 * (R - 2), 90: 2 * (R - 2)}),
             "off-centre 1.5 mm": (-t.HALF * AX + 1.5 * perp, AX, {60: 2 * (R - 3.5), 90: 2 * (R - 3.5)}),
             "tilted 3 deg": (-50.0 * m, m, {60: 2 * (R - 2 - 30 * np.sin(th)), 90: 2 * (R - 2 - 40 * np.sin(th))})}
    for name, kw in (("partial volume 0.5 mm", {}), ("hard-edged 0.5 mm", {"hard": True}),
                     ("partial volume 0.5x0.6x1.25 mm", {"spacing": (0.5, 0.6, 1.25)})):
        a = Assessor(build_distance_map(t.tube_ct(**kw), MaskParams(), threads=threads))
        for case, (entry, n, truth) in cases.items():
            for r in a.assess(entry, entry + n).results:
                L = int(r.length_mm)
                rows.append({"ct": name, "axis": case, "length_mm": L, "true_mm": round(truth[L], 3),
                             "measured_mm": round(r.max_safe_diameter_mm, 3),
                             "error_mm": round(r.max_safe_diameter_mm - truth[L], 3)})
    return rows


def big_ct() -> Volume:
    """512 x 512 x 300 at 0.78 x 0.78 x 1.0 mm: the 1 mm phantom resampled (cached on disk)."""
    from scipy import ndimage as ndi

    from engine.ct.phantom import load_or_build_phantom

    sp = np.array([400 / 512, 400 / 512, 1.0])
    org = np.array([-200 + sp[0] / 2, -140 + sp[1] / 2, -149.5])
    aff = np.diag([*sp, 1.0])
    aff[:3, 3] = org
    path = OUT / "ct512x512x300.npy"
    if path.is_file():
        return Volume(np.load(path), aff, {"format": "bench"})
    src, _ = load_or_build_phantom(OUT / "phantom-cache", 1.0)
    f = src.hu.astype(np.float32)
    hu = np.empty((512, 512, 300), np.int16)
    xs, ys = org[0] + sp[0] * np.arange(512), org[1] + sp[1] * np.arange(512)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    for k in range(300):
        p = np.stack([X.ravel(), Y.ravel(), np.full(X.size, org[2] + k)], 1)
        hu[:, :, k] = np.rint(ndi.map_coordinates(f, src.lps_to_index(p).T, order=1, cval=-1000)).reshape(512, 512)
    OUT.mkdir(parents=True, exist_ok=True)
    np.save(path, hu)
    return Volume(hu, aff, {"format": "bench"})


def big(threads: int, skip_cli: bool) -> dict:
    from engine.ct.phantom import ground_truth_plans

    vol = big_ct()
    plan = ground_truth_plans()["left"]
    doc = {"shape": list(vol.shape), "spacing_mm": [round(float(s), 4) for s in vol.spacing]}
    t = time.perf_counter()
    vol.content_hash()
    doc["hash_s"] = round(time.perf_counter() - t, 3)
    cache = Path(tempfile.mkdtemp(prefix="assess-bench-"))
    try:
        cpu0, t0 = time.process_time(), time.perf_counter()
        dm, cached = load_or_build(vol, MaskParams(), cache, threads)
        doc["build"] = {"wall_s": round(time.perf_counter() - t0, 2), "cpu_s": round(time.process_time() - cpu0, 2),
                        "stages_s": {k: round(v, 2) for k, v in dm.stages_s.items()},
                        "crop": list(dm.sd.shape), "cached": cached,
                        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)}
        doc["cache_file_mb"] = round(sum(f.stat().st_size for f in cache.iterdir()) / 2 ** 20, 1)
        loads = []
        for _ in range(3):
            t0 = time.perf_counter()
            dm2, cached = load_or_build(vol, MaskParams(), cache, threads)
            res = Assessor(dm2).assess(plan["entry"], plan["target"])
            loads.append(time.perf_counter() - t0)
            assert cached
        doc["cached_load_and_assess_s"] = {"median": round(float(np.median(loads)), 3), "all": [round(x, 3) for x in loads]}
        doc["plan_left"] = res.by_length()
        if not skip_cli:
            doc["cli"] = cli(vol, plan, cache)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    return doc


def cli(vol: Volume, plan: dict, cache: Path) -> dict:
    """`main.py assess` end to end on a .nii.gz of the big CT: cold (no map) and cached."""
    from engine.ct.io import load_ct, save_nifti

    nii = OUT / "ct512x512x300.nii.gz"
    if not nii.is_file():
        save_nifti(vol, nii)
    t0 = time.perf_counter()
    load_ct(nii)
    out = {"nifti_load_s": round(time.perf_counter() - t0, 2)}
    cfg = cache / "c.yaml"
    cfg.write_text(f"assessment: {{cache_folder: {cache / 'cli'}}}\n")
    vec = [",".join(f"{v:g}" for v in plan[k]) for k in ("entry", "target")]
    for name in ("cold", "cached"):
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, str(ROOT / "main.py"), "--config", str(cfg), "assess", "--ct", str(nii),
                            f"--entry={vec[0]}", f"--target={vec[1]}", "--json"], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        assert r.returncode == 0, r.stderr
        out[name] = {"process_wall_s": round(wall, 2),
                     "map_and_query_s": json.loads(r.stdout)["distance_map"]["seconds"]}
    return out


def live(threads: int) -> dict:
    from scipy import ndimage as ndi

    from engine.ct.phantom import ground_truth_plans, load_or_build_phantom

    vol, _ = load_or_build_phantom(OUT / "phantom-cache", 1.0)
    a = Assessor(load_or_build(vol, MaskParams(), OUT / "dmap-cache", threads)[0])
    plan = ground_truth_plans()["left"]
    e = np.asarray(plan["entry"])
    n0 = np.subtract(plan["target"], e)
    n0 /= np.linalg.norm(n0)
    rng = np.random.default_rng(0)
    poses = []
    for _ in range(3000):
        n = n0 + np.radians(5.0) * rng.standard_normal(3)
        n /= np.linalg.norm(n)
        poses.append((e - 8.0 * n + rng.normal(0, 3.0, 3), n))   # tip ~8 mm behind the bone
    a.assess_from_tip(*poses[0])                                  # compile / load the kernels
    t0 = time.perf_counter()
    found = sum(a.assess_from_tip(tip, n) is not None for tip, n in poses)
    dt = time.perf_counter() - t0

    def worker():                          # as the console runs it: off the GUI thread
        t = time.perf_counter()
        for tip, n in poses:
            a.assess_from_tip(tip, n)
        return time.perf_counter() - t

    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as pool:
        dt_worker = pool.submit(worker).result()
    s = np.linspace(20.0, 90.0, 281)
    pts = e + s[:, None] * n0
    outv, beyond = np.empty(len(pts)), np.empty(len(pts), np.int8)

    def numba_sample():
        K.sample_points(*a._args, np.ascontiguousarray(pts), outv, beyond)

    A = a.dmap.lps_to_crop()
    sd = a.dmap.sd

    def scipy_sample():
        ndi.map_coordinates(sd, A[:, :3] @ pts.T + A[:, 3:], order=1, cval=-a.dmap.band_mm)

    def per_call(f, k=2000):
        f()
        t = time.perf_counter()
        for _ in range(k):
            f()
        return (time.perf_counter() - t) / k * 1e6

    return {"queries_per_s": round(len(poses) / dt), "ms_per_query": round(dt / len(poses) * 1e3, 3),
            "worker_thread_queries_per_s": round(len(poses) / dt_worker),
            "axes_meeting_bone": found, "of": len(poses),
            "sampler_281_points_us": {"numba": round(per_call(numba_sample), 1),
                                      "scipy_map_coordinates": round(per_call(scipy_sample), 1)}}


def planning(threads: int) -> dict:
    from engine.ct.phantom import PHANTOM_LANDMARKS, load_or_build_phantom, s2ai_entry_seed
    from engine.ct.phantom_plans import clearance_along
    from engine.planning import auto_plan

    vol, plans = load_or_build_phantom(OUT / "phantom-cache", 1.0)
    t0 = time.perf_counter()
    a = Assessor(build_distance_map(vol, MaskParams(), threads=threads))
    out = {"phantom_voxel_mm": 1.0, "distance_map_s": round(time.perf_counter() - t0, 2)}
    for side in ("left", "right"):
        ap = auto_plan(a, side, s2ai_entry_seed(side), PHANTOM_LANDMARKS[f"aiis_{side}"])
        gt = a.assess(plans[side]["entry"], plans[side]["target"]).results[-1]
        out[side] = {**ap.to_json(), "designed_clearance_mm": plans[side]["clearance_mm"],
                     "continuous_model_clearance_mm": round(clearance_along(np.array(ap.plan.entry), ap.plan.direction), 2),
                     "designed_plan_measured_clearance_mm": round(gt.min_clearance_mm, 2)}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--skip-cli", action="store_true", help="skip the main.py runs on the 512 CT")
    args = ap.parse_args()
    K.use_threads(args.threads)
    doc = {"machine": {"cpus": os.cpu_count(), "load_avg_1min": round(os.getloadavg()[0], 2)}}
    doc["accuracy"] = accuracy(args.threads)
    doc["ct_512x512x300"] = big(args.threads, args.skip_cli)
    doc["live"] = live(args.threads)
    doc["planning"] = planning(args.threads)
    doc["machine"]["load_avg_1min_after"] = round(os.getloadavg()[0], 2)
    if args.json:
        json.dump(doc, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    print("accuracy (diameter, mm):")
    for r in doc["accuracy"]:
        print(f"  {r['ct']:<32} {r['axis']:<18} {r['length_mm']:>3} mm  true {r['true_mm']:6.2f}  "
              f"measured {r['measured_mm']:6.2f}  error {r['error_mm']:+.2f}")
    for k in ("ct_512x512x300", "live", "planning"):
        print(f"{k}: {json.dumps(doc[k], indent=1)}")
    print(f"machine: {doc['machine']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
