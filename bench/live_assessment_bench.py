"""The live predicted outcome inside the running engine: assessments per second, latency, drops.

    .venv/bin/python bench/live_assessment_bench.py [--seconds 10] [--voxel 1] [--json OUT]

Builds the whole stack on the real clock (the demo config: the 1 mm phantom, the simulated
OR at 60 Hz, the live DRR preview, 768 px shots), takes the left side's AP, inlet and
teardrop shots at the guidance's target poses, and in the drill step moves the cannula
continuously (a wobble of a few degrees about the plan, poses set at 100 Hz from a thread of
this script) for ``--seconds``, twice: with the C-arm at rest, then with the C-arm swinging
so the preview renders coarse frames all the time (the worst load on the 2 cores). Counts
the procedure's live AssessmentEvents (status ok) per second, the latency from the tool pose
the engine published (``t_pose``) to the event, the query's own time, and the poses dropped
(superseded before the worker took them). The machine is shared: say so with the numbers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


class Meter:
    def __init__(self):
        self.lock = threading.Lock()
        self.events = []

    def __call__(self, ev):
        from engine.procedure_events import AssessmentEvent

        if isinstance(ev, AssessmentEvent) and ev.kind == "live":
            with self.lock:
                self.events.append((time.monotonic(), ev))

    def window(self, t0, t1):
        with self.lock:
            return [e for t, e in self.events if t0 <= t < t1]


def wait_idle(stack, s=30.0):
    if not stack.procedure.wait_until_idle(s):
        raise RuntimeError("procedure not idle")


def to_drill(stack):
    """Left side: each view taken at the guidance's target joints, accepted."""
    proc, sim = stack.procedure, stack.sim_or
    proc.do("select_side", "left")
    wait_idle(stack)
    for view in ("ap", "inlet", "teardrop"):
        g = proc.guidance._compute()
        sim.set_carm(**dataclasses.asdict(g.joints_target))
        time.sleep(0.4)                                  # the shot's 200 ms pose window at rest
        proc.do("capture")
        wait_idle(stack)
        deadline = time.monotonic() + 30
        while proc.state().pending is None:
            if time.monotonic() > deadline:
                raise RuntimeError("no shot")
            time.sleep(0.05)
        proc.do("accept")
        wait_idle(stack)
    assert proc.state().step == "drill", proc.state().step


def phase(stack, meter, plan, seconds, swing):
    """Wobble the cannula (and swing the C-arm when ``swing``) for ``seconds``; the numbers."""
    sim = stack.sim_or
    entry, target = np.asarray(plan["entry"], float), np.asarray(plan["target"], float)
    n = (target - entry) / np.linalg.norm(target - entry)
    u = np.cross(n, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    j0 = sim.carm_joints()
    stop = threading.Event()

    def mover():
        t0 = time.monotonic()
        while not stop.is_set():
            t = time.monotonic() - t0
            a = math.radians(3.0)
            d = n + a * math.sin(2 * math.pi * 0.7 * t) * u + a * math.cos(2 * math.pi * 0.5 * t) * w
            d /= np.linalg.norm(d)
            sim.set_tool_pose(entry - 10.0 * d, d)
            if swing:
                sim.set_carm(orbital=j0.orbital + 8.0 * math.sin(2 * math.pi * 0.25 * t))
            time.sleep(0.01)

    th = threading.Thread(target=mover, name="bench-mover", daemon=True)
    time.sleep(0.5)
    t0 = time.monotonic()
    th.start()
    time.sleep(seconds)
    t1 = time.monotonic()
    stop.set()
    th.join()
    if swing:
        sim.set_carm(orbital=j0.orbital)
    evs = meter.window(t0 + 0.5, t1)                     # after the mover's first poses
    ok = [e for e in evs if e.status == "ok"]
    span = t1 - t0 - 0.5
    lat = np.array([(e.t - e.t_pose) * 1e3 for e in ok])
    q = np.array([e.compute_ms for e in ok])
    preview = stack.engine._worker.rendered if stack.engine._worker else 0
    return {"swinging_carm": swing, "seconds": round(span, 2), "assessments_per_s": round(len(ok) / span, 1),
            "other_status": sorted({e.status for e in evs} - {"ok"}),
            "latency_ms_p50": round(float(np.median(lat)), 2) if len(lat) else None,
            "latency_ms_p95": round(float(np.percentile(lat, 95)), 2) if len(lat) else None,
            "query_ms_p50": round(float(np.median(q)), 3) if len(q) else None,
            "query_ms_p95": round(float(np.percentile(q, 95)), 3) if len(q) else None,
            "preview_frames_rendered_total": preview,
            "verdicts": {v: sum(e.verdict == v for e in ok) for v in ("ok", "tight", "breach")}}


def main() -> int:
    from engine.config import load_config
    from engine.ct.source import load_configured_ct
    from engine.stack import build_stack

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--voxel", type=float, default=1.0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    cfg = load_config(ROOT / "config" / "default.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        cfg = dataclasses.replace(cfg, ct=dataclasses.replace(cfg.ct, phantom_voxel_mm=args.voxel),
                                  session=dataclasses.replace(cfg.session, folder=tmp, min_free_gb=0.0))
        ct = load_configured_ct(cfg)
        stack = build_stack(cfg, Path(tmp) / "s", ct=ct)
        meter = Meter()
        stack.procedure.subscribe(meter)
        t0 = time.perf_counter()
        stack.start()
        try:
            ready = stack.procedure.assessment.wait_ready(120.0)
            build_s = time.perf_counter() - t0
            to_drill(stack)
            out = {"ct": ct.label, "threads_numba": cfg.threads.numba, "assessor_ready": ready,
                   "assessor_ready_s": round(build_s, 2),
                   "phases": [phase(stack, meter, ct.plans["left"], args.seconds, swing) for swing in (False, True)],
                   "dropped_poses_total": stack.procedure.assessment.dropped}
        finally:
            stack.stop()
    print(json.dumps(out, indent=1))
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
