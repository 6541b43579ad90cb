"""``python main.py bench [--ct CT] [--json]``: DRR speed and accuracy on this machine.

Per CT (the built-in phantom, or ``--ct``; plus, unless ``--no-grid512``, the same CT
resampled to the quality bar's 512×512×133 grid at 0.7×0.7×2.5 mm): mono and poly at 256²
and 512² of the AP view, median ms of ``--frames`` renders after warm-up (the two modes
alternating frame by frame), samples per second, and the error against the 0.25 mm
reference; for the first CT also the inlet and teardrop views' times. Then a fresh process renders a
512×512×400 CT and reports its peak resident memory (``--no-memory`` skips it). The
phantom's AP, inlet and teardrop DRRs are saved under ``bench/out/``. ``--json`` prints
one ``bench/1`` document (``resources/schemas/bench.schema.json``).

``--full``: the one table (``engine/bench_table.py``): the above plus the torch backend on the
512×512×133 grid (3 timed frames: on a CPU it takes seconds a frame), the console's GUI-thread block (30 s unless ``--gui-seconds`` says), the
first preview after opening a CT (bench/first_preview.py), the machine's details and the
slow trials' latest results read from ``bench/out/*.json`` (kill-and-resume, soak, fuzzing:
their own scripts write them). Prints the table (Markdown) and writes the document to
``OUT_DIR/bench_full.json`` and the table to ``OUT_DIR/bench_full.md``.
"""

from __future__ import annotations

import json
import sys

from engine.cli import UsageError, non_negative

# the bars of DESIGN.md "Quality bars" (and of bench --full's table), not looser ones
TARGETS = {"mono_256_ms": 35.0, "mono_512_ms": 110.0, "rel_rms_percent": 0.1,
           "poly_over_mono": 1.4, "peak_rss_mb": 2048.0, "latency_ms_p95": 50.0,
           "gui_max_block_ms": 33.0}


def add_arguments(p) -> None:
    p.add_argument("--ct", metavar="CT", help="CT to measure instead of the built-in phantom")
    p.add_argument("--json", action="store_true", help="print a bench/1 JSON document")
    p.add_argument("--frames", type=int, default=10, metavar="N", help="timed renders (>= 10)")
    p.add_argument("--backend", choices=("auto", "cpu", "torch"), default="cpu")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="CPU threads (default: the config's threads.numba, 2)")
    p.add_argument("--step", type=float, default=None, metavar="MM", help="default: the config's (1 mm)")
    p.add_argument("--no-grid512", action="store_true", help="skip the 512x512x133 resampled CT")
    p.add_argument("--no-memory", action="store_true", help="skip the 512x512x400 memory probe")
    p.add_argument("--no-accuracy", action="store_true", help="skip the 0.25 mm reference renders")
    p.add_argument("--out-dir", default="bench/out", metavar="DIR", help="where the PNGs go")
    p.add_argument("--latency-seconds", type=non_negative, default=20.0, metavar="S",
                   help="tracking-to-preview latency run with a moving C-arm (0 skips; 120 for the soak)")
    p.add_argument("--full", action="store_true",
                   help="everything in one table (torch backend, GUI block, first preview, machine, the slow "
                        "trials' latest results from bench/out/); writes OUT_DIR/bench_full.json and .md")
    p.add_argument("--table-only", action="store_true",
                   help="measure nothing: re-read the slow trials' results into the last --full document "
                        "(OUT_DIR/bench_full.json) and print its table again")
    p.add_argument("--gui-seconds", type=non_negative, default=0.0, metavar="S",
                   help="also measure the console's longest GUI-thread block during an S-second "
                        "simulated hunt and as long aligning with the trajectory live (runs bench/gui_block.py under "
                        "xvfb-run; 30 for the issue's figure)")


def _load_ct(args):
    """(volume, plans, label)."""
    cfg = getattr(args, "cfg", None)
    if args.ct:
        from engine.ct.io import load_ct

        ct_cfg = getattr(cfg, "ct", None)
        return load_ct(args.ct, nrrd_space=getattr(ct_cfg, "nrrd_space", None),
                       allow_non_ct=getattr(ct_cfg, "allow_non_ct", False)), None, args.ct
    from engine.ct.phantom import load_or_build_phantom

    voxel = cfg.ct.phantom_voxel_mm if cfg is not None else 1.0
    cache = cfg.resolve(cfg.ct.cache_folder) if cfg is not None else ".xguidear-cache"
    vol, plans = load_or_build_phantom(cache, voxel)
    return vol, plans, f"pelvis phantom ({voxel:g} mm)"


def _measure_ct(name, vol, plans, args, settings, log, all_views=False, accuracy=True, frames=None,
                warmup=2) -> dict:
    """One CT's timings (``frames`` timed renders per mode and size, default ``--frames``)."""
    from engine.drr import benchmark as bm
    from engine.drr.projector import Projector

    entry = {"name": name, "shape": list(vol.shape),
             "spacing_mm": [round(float(s), 4) for s in vol.spacing], "results": []}
    with Projector(vol, backend=settings["backend"], threads=settings["threads"],
                   step_mm=settings["step_mm"], kvp=settings["kvp"]) as proj:
        entry["backend"] = proj.backend
        for size in (256, 512):
            view = bm.standard_views(vol, plans, size)["ap"]
            times = bm.time_renders(proj, view, ("mono", "poly"), frames or args.frames, warmup)
            for mode in ("mono", "poly"):
                t = times[mode]
                n = proj.count_samples(view, mode=mode)
                r = {"mode": mode, "size": size, "step_mm": settings["step_mm"], **t,
                     "samples": n, "samples_per_s": n / (t["ms_median"] / 1e3),
                     "rel_rms_percent": None}
                if accuracy and not args.no_accuracy and (mode == "mono" or size == 256):
                    img = proj.render(view, mode=mode).raw
                    ref = bm.reference_raw(vol, view, mode, proj)
                    r["rel_rms_percent"] = 100.0 * bm.rel_rms(img, ref)
                entry["results"].append(r)
                acc = "" if r["rel_rms_percent"] is None else f", error {r['rel_rms_percent']:.3f} %"
                log(f"  {name}: {mode} {size}²: {t['ms_median']:.1f} ms (min {t['ms_min']:.1f})"
                    f", {r['samples_per_s'] / 1e9:.2f} G samples/s{acc}")
        if all_views:       # the other S2AI views: oblique rays, informative only
            entry["other_views"] = []
            for size in (256, 512):
                for vname, view in bm.standard_views(vol, plans, size).items():
                    if vname == "ap":
                        continue
                    times = bm.time_renders(proj, view, ("mono", "poly"), args.frames)
                    err = None
                    if size == 256 and not args.no_accuracy:
                        err = 100.0 * bm.rel_rms(proj.render(view, mode="mono").raw,
                                                 bm.reference_raw(vol, view, "mono", proj))
                    entry["other_views"].append({"view": vname, "size": size, **{
                        f"{m}_ms_median": t["ms_median"] for m, t in times.items()},
                        "mono_rel_rms_percent": err})
                    acc = "" if err is None else f", mono error {err:.3f} %"
                    log(f"  {name}: {vname} {size}²: mono {times['mono']['ms_median']:.1f} ms, "
                        f"poly {times['poly']['ms_median']:.1f} ms{acc}")
    ms = {(r["mode"], r["size"]): r["ms_median"] for r in entry["results"]}
    entry["poly_over_mono"] = {str(s): ms[("poly", s)] / ms[("mono", s)] for s in (256, 512)}
    return entry


def _save_images(vol, plans, settings, out_dir, log) -> list[str]:
    from pathlib import Path

    import cv2
    import numpy as np

    from engine.drr import benchmark as bm
    from engine.drr.display import DisplaySettings, to_display
    from engine.drr.noise import NoiseSettings, add_noise
    from engine.drr.projector import Projector

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    with Projector(vol, backend=settings["backend"], threads=settings["threads"],
                   step_mm=settings["step_mm"], kvp=settings["kvp"]) as proj:
        for name, view in bm.standard_views(vol, plans, 512).items():
            raw = proj.render(view, mode="poly").raw
            noisy = add_noise(raw, NoiseSettings(), np.random.default_rng(0))
            for suffix, img in (("", noisy), ("_clean", raw)):
                p = out / f"{name}{suffix}.png"
                cv2.imwrite(str(p), to_display(img, DisplaySettings(bone_dark=settings["bone_dark"])))
                paths.append(str(p))
    log(f"  images: {', '.join(paths)}")
    return paths


def run(args) -> int:
    import platform

    if args.table_only:
        return _table_only(args)

    if args.frames < 10:
        raise UsageError(f"--frames must be at least 10, got {args.frames}")
    cfg = getattr(args, "cfg", None)
    threads = args.threads or getattr(getattr(cfg, "threads", None), "numba", 2)
    if threads < 1:
        raise UsageError(f"--threads must be >= 1, got {threads}")
    step = args.step if args.step is not None else getattr(getattr(cfg, "drr", None), "step_mm", 1.0)
    if not 0.05 <= step <= 10:
        raise UsageError(f"--step must be within 0.05..10 mm, got {step}")
    drr = getattr(cfg, "drr", None)
    settings = {"backend": args.backend, "threads": threads, "step_mm": step,
                "kvp": getattr(drr, "kvp", 90), "bone_dark": getattr(drr, "bone_dark", True)}

    def log(msg):
        (sys.stderr if args.json else sys.stdout).write(msg + "\n")
        (sys.stderr if args.json else sys.stdout).flush()

    import numba

    from engine.drr import benchmark as bm

    vol, plans, label = _load_ct(args)
    log(f"CT: {label}, shape {vol.shape}; {threads} threads, step {step:g} mm")
    from engine.bench_table import machine_info

    machine = machine_info(opengl=args.full)
    doc = {"schema": "bench/1", "full": bool(args.full), "backend": None, "threads": threads,
           "numba_threads": min(threads, numba.config.NUMBA_NUM_THREADS), "machine": machine,
           "versions": {"numba": numba.__version__, "python": platform.python_version(), "torch": machine["torch"]},
           "step_mm": step, "kvp": settings["kvp"], "frames": args.frames, "warmup": 2,
           "reference_step_mm": 0.25, "targets": TARGETS, "cts": [], "memory": None,
           "images": []}
    doc["cts"].append(_measure_ct(label, vol, plans, args, settings, log, all_views=True))
    doc["backend"] = doc["cts"][0]["backend"]
    doc["images"] = _save_images(vol, plans, settings, args.out_dir, log)
    if not args.no_grid512:
        log("resampling to 512x512x133 (0.7x0.7x2.5 mm)...")
        grid = bm.resample_to_grid(vol)
        doc["cts"].append(_measure_ct("512x512x133 resampled", grid, None, args, settings, log))
        if args.full:
            log("torch backend on the same grid (3 frames after 1 warm-up: informative on a CPU)...")
            doc["torch"] = _measure_ct("512x512x133 resampled", grid, None, args, {**settings, "backend": "torch"},
                                       log, accuracy=False, frames=3, warmup=1)
        del grid
    if not args.no_memory:
        log("memory probe: 512x512x400 CT in a fresh process...")
        doc["memory"] = bm.memory_probe((512, 512, 400), threads)
        log(f"  peak RSS {doc['memory']['peak_rss_mb']:.0f} MB")
    if args.latency_seconds > 0 and (cfg is None or args.ct):
        doc["preview_latency"] = {"skipped": "needs the built-in phantom's views and a config (no --ct)"}
    elif args.latency_seconds > 0:
        from engine.bench_latency import measure_preview_latency

        log(f"preview latency: {args.latency_seconds:g} s with the C-arm moving at 60 Hz updates...")
        doc["preview_latency"] = measure_preview_latency(cfg, args.latency_seconds)
        log(f"  p50 {doc['preview_latency'].get('latency_ms_p50', float('nan')):.0f} ms, "
            f"p95 {doc['preview_latency'].get('latency_ms_p95', float('nan')):.0f} ms, "
            f"{doc['preview_latency'].get('fps_moving', 0):.1f} fps")
    if args.full and args.gui_seconds == 0:
        args.gui_seconds = 30.0
    if args.gui_seconds > 0:
        doc["gui"] = _gui_block(args, log)
    doc["verdict"] = _verdict(doc)
    if args.full:
        _full_table(doc, args, log)
    if args.json:
        json.dump(doc, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        for k, v in doc["verdict"].items():
            log(f"{k}: {v}")
    return 0


def _table_only(args) -> int:
    """``--table-only``: the last --full document with the slow trials read again."""
    from pathlib import Path

    path = Path(args.out_dir) / "bench_full.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise UsageError(f"--table-only needs a bench --full result in {path} ({exc})") from None
    _full_table(doc, args, lambda msg: (sys.stderr if args.json else sys.stdout).write(msg + "\n"), measure=False)
    if args.json:
        json.dump(doc, sys.stdout, indent=1)
        sys.stdout.write("\n")
    return 0


def _full_table(doc, args, log, measure: bool = True) -> None:
    """First preview (unless not ``measure``), the slow trials' latest results, the table;
    printed and written."""
    from pathlib import Path

    from engine import bench_table
    from engine.session_store import atomic_write, to_json

    if measure:
        log("first preview after opening a 512x512x133 CT (bench/first_preview.py)...")
        doc["first_preview"] = bench_table.first_preview()
    out = Path(args.out_dir)
    doc["trials"] = bench_table.latest_trials(out)
    doc["table"] = bench_table.rows(doc)
    text = bench_table.format_table(doc["table"], doc["machine"])
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "bench_full.json", to_json(doc))
    atomic_write(out / "bench_full.md", (text + "\n").encode("utf-8"))
    (sys.stderr if args.json else sys.stdout).write(text + "\n")
    log(f"written: {out / 'bench_full.json'}, {out / 'bench_full.md'}")


def _gui_block(args, log) -> dict:
    """Run bench/gui_block.py (the console, offscreen) in its own process, once per phase:
    the hunt (the C-arm swept, the live preview, a shot) and the alignment (three views
    accepted, the trajectory live on all three, the 3D view following the cannula). The
    hunt's result, ``max_block_ms`` the longest of both, each phase's under ``phases``."""
    import subprocess
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "bench" / "gui_block.py"
    phases = {}
    for phase, what in (("hunt", "simulated hunt"), ("align", "alignment, trajectory live on three views")):
        cmd = ["xvfb-run", "-a", "-s", "-screen 0 1920x1080x24", sys.executable, str(script),
               "--seconds", str(args.gui_seconds), "--phase", phase]
        if getattr(args, "config", None):
            cmd += ["--config", str(args.config)]
        log(f"GUI block: {args.gui_seconds:g} s {what} in the console...")
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=args.gui_seconds + 300)
        if r.returncode != 0:
            return {"error": f"{phase}: " + (r.stderr.strip().splitlines() or ["failed"])[-1]}
        phases[phase] = out = json.loads(r.stdout)
        log(f"  longest GUI block {out['max_block_ms']:.0f} ms"
            + (f", {out['preview_fps']:.1f} preview fps" if phase == "hunt" else
               f", {out['overlay_events'] / args.gui_seconds:.0f} trajectory updates/s, "
               f"{out.get('view3d_frames', 0) / args.gui_seconds:.1f} 3D frames/s"))
    return {**phases["hunt"], "max_block_ms": max(p["max_block_ms"] for p in phases.values()), "phases": phases}


def _verdict(doc) -> dict:
    """Measured value and pass/fail against each target, on the 512x512x133 CT when present."""
    ct = doc["cts"][-1]
    ms = {(r["mode"], r["size"]): r for r in ct["results"]}
    errs = [r["rel_rms_percent"] for r in ct["results"] if r["mode"] == "mono"
            and r["rel_rms_percent"] is not None]
    out = {"ct": ct["name"],
           "mono_256_ms": ms[("mono", 256)]["ms_median"], "mono_512_ms": ms[("mono", 512)]["ms_median"],
           "poly_over_mono": max(ct["poly_over_mono"].values()),
           "rel_rms_percent": max(errs) if errs else None,
           "peak_rss_mb": doc["memory"]["peak_rss_mb"] if doc["memory"] else None,
           "latency_ms_p95": (doc.get("preview_latency") or {}).get("latency_ms_p95"),
           "gui_max_block_ms": (doc.get("gui") or {}).get("max_block_ms")}
    out["pass"] = {k: (out[k] is not None and out[k] <= TARGETS[k]) for k in TARGETS}
    return out
