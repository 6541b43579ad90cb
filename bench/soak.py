"""Soak: the console for 10 minutes with the simulated OR tracking at 60 Hz, the C-arm always
moving (continuous preview rendering) and a shot every 20 s; resources must not grow.

    .venv/bin/python bench/soak.py [--minutes 10] [--warmup-s 60] [--shot-every-s 20]
                                   [--config FILE] [--json bench/out/soak.json]

Opens the real console (``ConsoleApp``, under ``xvfb-run`` when there is no display; the
script re-runs itself there) on the demo config with its session in a temporary folder,
selects the left side and sweeps the C-arm as an assistant hunting a view does (60 Hz
updates, never at rest). Every ``--shot-every-s`` it captures a shot and rejects it 3 s
later (the workflow stays in the AP hunt, so the run can go on for hours). Every 5 s it
samples: resident memory (VmRSS), open file descriptors, Python and native threads, the
queues (the Qt bridge's pending events, the procedure's action queue, the engine thread's
render results, the simulated tracker's pending samples) and the GUI thread's longest block.
Latency: for every preview frame the GUI thread receives, our monotonic clock minus the
acquisition time of the tracking frame it was rendered for, taken right after the panel got
its image (the repaint follows in the same event-loop turn).

Verdict (after ``--warmup-s``): RSS growth < 5 % (the median of the last minute against the
median of the first minute after warm-up), no queue growth (every queue's fitted trend over
the run below 2 items, none above 50), latency p95 of the last quarter within
25 % (and 10 ms) of the first quarter's, no file-descriptor or thread growth. The console
keeps every shot's images for its thumbnails, so RSS also grows with shots; that part is
measured and reported apart (``rss_per_shot_mb``). Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


def native_threads() -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("Threads:"))


def queues(capp) -> dict:
    """Lengths of every queue between the tracker and the pixels."""
    c, st = capp.controller, capp.stack
    b = c.bridge
    with b._lock:
        bridge = len(b._queue) + len(b._latest)
    return {"bridge": bridge, "procedure": st.procedure.backlog(), "engine_results": len(st.engine._results),
            "tracker_pending": len(getattr(st.tracking, "_pending", ()))}


def sample(capp, t: float, shots: int) -> dict:
    """One sample of the running console: resources, queues, the GUI's longest block since
    the last reset, the C-arm marker's samples received so far (0 before the first)."""
    c, stack = capp.controller, capp.stack
    counts = stack.tracking.stats().markers.get(capp.cfg.markers.carm)
    return {"t": round(t, 2), "rss_mb": round(rss_mb(), 1), "fds": len(os.listdir("/proc/self/fd")),
            "py_threads": threading.active_count(), "native_threads": native_threads(), "shots": shots,
            "frames": c.frames, "block_ms": round(c.block_meter.max_block_s * 1e3, 1),
            "tracking_received": counts.received if counts is not None else 0, **queues(capp)}


def _ensure_display(argv) -> int | None:
    if os.environ.get("DISPLAY") or os.environ.get("XG_NO_REEXEC"):
        return None
    env = {**os.environ, "XG_NO_REEXEC": "1"}
    return subprocess.call(["xvfb-run", "-a", "-s", "-screen 0 1920x1080x24", sys.executable, __file__] + argv,
                           env=env)


def run(a) -> dict:
    from engine.ct.phantom import view_direction, view_target
    from engine.events import PreviewFrameEvent
    from gui_block import close_console, open_console

    app, capp = open_console(a.config, "xg-soak-")
    if capp is None:
        return {"error": "the console did not start"}
    c, stack = capp.controller, capp.stack
    lat: list[tuple[float, float]] = []
    clock = stack.engine.clock
    c.bridge.on(PreviewFrameEvent, lambda ev: lat.append((time.monotonic(), (clock() - ev.t_tracking) * 1e3)))
    stack.procedure.do("select_side", "left")
    base = stack.sim_or.aim_carm(view_direction("ap"), view_target("ap"))
    duration = a.minutes * 60.0
    samples, shots = [], 0
    t0 = time.monotonic()
    next_move, next_sample, next_shot, reject_at = t0, t0, t0 + a.warmup_s / 2, None
    while (t := time.monotonic() - t0) < duration:
        now = time.monotonic()
        if now >= next_move:            # an assistant hunting: slow sweeps, never at rest
            stack.sim_or.set_carm(orbital=base.orbital + 10 * math.sin(0.5 * t) + 0.3 * math.sin(7 * t),
                                  angular=base.angular + 12 * math.sin(0.31 * t),
                                  lift=base.lift, wigwag=base.wigwag, inout=base.inout)
            next_move += 1 / 60
        if now >= next_shot:
            stack.procedure.do("capture")
            shots += 1
            reject_at, next_shot = now + 3.0, next_shot + a.shot_every_s
        if reject_at is not None and now >= reject_at:
            stack.procedure.do("reject")
            reject_at = None
        if now >= next_sample:
            samples.append(sample(capp, t, shots))
            c.block_meter.reset()
            next_sample += 5.0
        app.processEvents()
        time.sleep(0.002)
    on_disk = sum(1 for p in (stack.session.folder / "shots").iterdir() if p.is_dir())
    close_console(app, capp)
    return judge(a, samples, lat, shots, on_disk, stack.tracking.stats().overflows)


def judge(a, samples, lat, shots, on_disk, overflows) -> dict:
    warm = [s for s in samples if s["t"] >= a.warmup_s]
    if len(warm) < 8:
        return {"error": "too short a run for a verdict", "samples": samples}
    first_min = [s for s in warm if s["t"] < warm[0]["t"] + 60]
    last_min = [s for s in warm if s["t"] > warm[-1]["t"] - 60]
    rss0, rss1 = float(np.median([s["rss_mb"] for s in first_min])), float(np.median([s["rss_mb"] for s in last_min]))
    shots0 = float(np.median([s["shots"] for s in first_min]))
    shots1 = float(np.median([s["shots"] for s in last_min]))
    # RSS against shots taken: the slope is what each retained shot costs
    x, y = np.array([s["shots"] for s in warm], float), np.array([s["rss_mb"] for s in warm])
    per_shot = float(np.polyfit(x, y, 1)[0]) if np.ptp(x) > 0 else 0.0
    growth = (rss1 - rss0) / rss0 * 100
    growth_wo_shots = (rss1 - rss0 - per_shot * (shots1 - shots0)) / rss0 * 100
    q = max(1, len(warm) // 4)
    qnames = ("bridge", "procedure", "engine_results", "tracker_pending")
    queue_first = {k: max(s[k] for s in warm[:q]) for k in qnames}
    queue_last = {k: max(s[k] for s in warm[-q:]) for k in qnames}
    tw = np.array([s["t"] for s in warm])
    # a queue that builds up rises steadily; jitter (the simulated tracker's samples waiting out
    # its latency) does not: the fitted trend over the whole run, in items
    queue_trend = {k: round(float(np.polyfit(tw, [s[k] for s in warm], 1)[0] * np.ptp(tw)), 2) for k in qnames}
    ms = np.array([m for t, m in lat if t - lat[0][0] >= a.warmup_s]) if lat else np.array([])
    lq = max(1, len(ms) // 4)
    p95_first, p95_last = float(np.percentile(ms[:lq], 95)), float(np.percentile(ms[-lq:], 95))
    span = warm[-1]["t"] - warm[0]["t"]
    fps = (warm[-1]["frames"] - warm[0]["frames"]) / span
    rate = (warm[-1]["tracking_received"] - warm[0]["tracking_received"]) / span
    growth_of = lambda k: max(s[k] for s in warm[-q:]) - max(s[k] for s in warm[:q])   # noqa: E731
    out = {"minutes": a.minutes, "warmup_s": a.warmup_s, "shot_every_s": a.shot_every_s, "shots": shots,
           "shots_on_disk": on_disk, "preview_fps": round(fps, 1), "tracking_rate_hz": round(rate, 1),
           "tracking_overflows": overflows,
           "rss_mb_after_warmup": round(rss0, 1), "rss_mb_end": round(rss1, 1),
           "rss_growth_percent": round(growth, 2), "rss_per_shot_mb": round(per_shot, 2),
           "rss_growth_percent_without_shots": round(growth_wo_shots, 2),
           "latency_ms_p50": round(float(np.percentile(ms, 50)), 1),
           "latency_ms_p95": round(float(np.percentile(ms, 95)), 1),
           "latency_ms_p95_first_quarter": round(p95_first, 1), "latency_ms_p95_last_quarter": round(p95_last, 1),
           "queue_max_first_quarter": queue_first, "queue_max_last_quarter": queue_last,
           "queue_trend_items": queue_trend,
           "fd_growth": growth_of("fds"), "py_thread_growth": growth_of("py_threads"),
           "native_thread_growth": growth_of("native_threads"),
           "gui_max_block_ms": max(s["block_ms"] for s in warm), "samples": samples}
    out["verdict"] = {
        "rss_growth_below_5_percent": growth < 5.0,
        "rss_growth_without_shots_below_5_percent": growth_wo_shots < 5.0,
        "no_queue_growth": all(queue_trend[k] < 2 and queue_last[k] <= 50 for k in qnames),
        "latency_p95_stable": p95_last <= max(1.25 * p95_first, p95_first + 10.0),
        "no_fd_growth": out["fd_growth"] <= 0, "no_thread_growth": out["native_thread_growth"] <= 0
        and out["py_thread_growth"] <= 0, "all_shots_on_disk": on_disk == shots}
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--warmup-s", type=float, default=60.0)
    ap.add_argument("--shot-every-s", type=float, default=20.0)
    ap.add_argument("--config", default=str(ROOT / "config" / "default.yaml"))
    ap.add_argument("--json", type=Path, help="also write the result here (e.g. bench/out/soak.json)")
    a = ap.parse_args(argv)
    if (rc := _ensure_display(argv)) is not None:
        return rc
    out = {"schema": "soak/1", "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "command": "bench/soak.py " + " ".join(argv), **run(a)}
    print(json.dumps({k: v for k, v in out.items() if k != "samples"}, indent=1))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.with_suffix(".tmp").write_text(json.dumps(out, indent=1))
        a.json.with_suffix(".tmp").replace(a.json)
    return 0 if out.get("verdict") and all(out["verdict"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
