"""View guidance in the headless autopilot: X-rays per side and C-arm moves per view, with the
assistant's default imprecision and with perfect hands (and, for comparison, the script
without guidance), over several seeds; the predicted and
achieved safe diameters per side.

    .venv/bin/python bench/guidance_bench.py [--seeds 0-9] [--voxel 2] [--sides left,right]
        [--variants exact,default,unguided] [--json OUT]

Each run is ``main.py autopilot --headless`` in this process (the 2 mm phantom and 384 px
shots by default: CI speed), with ``ProcedureScript`` swapped for one whose assistant has
the given imprecision. Prints one line per run and a summary; seconds per run on 2 cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


@contextmanager
def script_with(imprecision, guided: bool = True):
    """``run_headless`` with the assistant's imprecision set, guided or not (the runner
    imports the script class at call time)."""
    import engine.autopilot.script as script

    original = script.ProcedureScript

    class Script(original):
        def __init__(self, *a, **k):
            super().__init__(*a, carm_imprecision=imprecision, guided=guided, **k)
    script.ProcedureScript = Script
    try:
        yield
    finally:
        script.ProcedureScript = original


def run_one(cfg, seed: int, sides, imprecision, guided: bool = True) -> dict:
    from engine.autopilot.runner import run_headless

    with tempfile.TemporaryDirectory() as tmp, script_with(imprecision, guided):
        t0 = time.perf_counter()
        res = run_headless(cfg, Path(tmp) / "out", sides, seed)
        wall = time.perf_counter() - t0
    out = {"seed": seed, "finished": res.error is None, "error": res.error, "wall_s": round(wall, 1), "sides": {}}
    for side in sides:
        rep = res.report["sides"].get(side, {})
        dec = [d for d in res.summary["decisions"] if d["side"] == side]
        moves = {v: sum(1 for d in dec if d["event"] == "move" and d["view"] == v) for v in ("ap", "inlet", "teardrop")}
        if not guided:        # unguided moves are not logged: each look but the shot's is followed by one
            moves = {v: sum(1 for d in dec if d["event"] == "look" and d["view"] == v) for v in moves}
        sd = next((d for d in dec if d["event"] == "safe_diameter"), {})
        out["sides"][side] = {"xrays": rep.get("total_xrays"),
                              "views": {v: c["xrays"] for v, c in rep.get("views", {}).items()},
                              "rejected": sum(c["rejected"] for c in rep.get("views", {}).values()),
                              "moves": moves, "predicted_mm": sd.get("predicted_mm"),
                              "achieved_mm": sd.get("achieved_mm")}
    return out


def parse_seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(v) for v in text.split(",")]


def main() -> int:
    from engine.autopilot.assistant import CARM_IMPRECISION, EXACT
    from engine.config import load_config

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--voxel", type=float, default=2.0)
    ap.add_argument("--sides", default="left,right")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--variants", default="exact,default",
                    help="exact (guided, perfect hands), default (guided), unguided (the pre-guidance script)")
    args = ap.parse_args()
    cfg = load_config(ROOT / "config" / "default.yaml")
    cfg = dataclasses.replace(cfg, ct=dataclasses.replace(cfg.ct, phantom_voxel_mm=args.voxel),
                              xray=dataclasses.replace(cfg.xray, image_px=384),
                              session=dataclasses.replace(cfg.session, min_free_gb=0.0))
    sides = tuple(args.sides.split(","))
    results = {}
    variants = {"exact": (EXACT, True), "default": (CARM_IMPRECISION, True), "unguided": (CARM_IMPRECISION, False)}
    for name in args.variants.split(","):
        imp, guided = variants[name]
        runs = []
        for seed in parse_seeds(args.seeds):
            r = run_one(cfg, seed, sides, imp, guided)
            runs.append(r)
            print(name, json.dumps(r), flush=True)
        results[name] = runs
        for side in sides:
            xr = [r["sides"][side]["xrays"] for r in runs if r["finished"]]
            mv = [sum(r["sides"][side]["moves"].values()) for r in runs if r["finished"]]
            if xr:
                print(f"{name} {side}: finished {len(xr)}/{len(runs)}, X-rays per side min {min(xr)} "
                      f"mean {statistics.mean(xr):.2f} max {max(xr)}; runs with <= 4: "
                      f"{sum(x <= 4 for x in xr)}/{len(xr)}; C-arm moves per side mean {statistics.mean(mv):.1f}",
                      flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
