"""The console's longest GUI-thread block during a simulated hunt (run under xvfb-run).

Opens the real console on the demo config, selects a side and sweeps the simulated C-arm
the way an assistant swings it to a view (``engine.bench_latency.hunting_sweep``, 60 Hz
updates; fast enough that nearly every update asks for a new preview frame) for
``--seconds``, while a 10 ms timer on the GUI thread records the longest gap between its
ticks (``GuiBlockMeter``). Captures one shot half-way so the shot's path is exercised too.
``--phase align`` measures the alignment instead: the three views accepted, the cannula moved
by hand with its trajectory redrawn live on all three. The console runs its own event loop
(``app.exec()``) and the simulated hand moves the C-arm or cannula from a thread of its own,
as tracker input arrives in the OR; ``--hand-on-gui`` moves them from the GUI thread in a
``processEvents()`` loop instead (the method before 2026-12-22: its 2 ms sleeps and the hand's
own work counted as GUI time). Prints one JSON object: the block, the preview frames shown and
asked for per second, the overlay updates received.

    xvfb-run -a python bench/gui_block.py --seconds 30
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def open_console(config: str, prefix: str):
    """``(app, capp)``: the real console on ``config``, its session in a fresh temporary
    folder, running (the CT loaded, the stack started); ``(app, None)`` if it did not start."""
    import dataclasses
    import tempfile

    from console.app import ConsoleApp, make_app
    from engine.config import load_config

    cfg = load_config(config)
    tmp = tempfile.mkdtemp(prefix=prefix)
    cfg = dataclasses.replace(cfg, session=dataclasses.replace(cfg.session, folder=tmp, min_free_gb=0.0))
    app = make_app()
    capp = ConsoleApp(cfg)
    capp.win.resize(1900, 1050)
    capp.start()
    return app, (capp if capp.wait_until_running() else None)


def close_console(app, capp) -> None:
    capp.win.close()
    app.processEvents()
    capp.shutdown()
    capp.win.view3d.close_vtk()


def accept_views(app, stack) -> None:
    """AP, inlet and teardrop of the left side captured and accepted at their views."""
    from engine.ct.phantom import view_direction, view_target

    for view in ("ap", "inlet", "teardrop"):
        stack.sim_or.aim_carm(view_direction(view, "left"), view_target(view, "left"))
        for action in ("capture", "accept"):
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.0:        # the tracker sees the C-arm at rest
                app.processEvents()
                time.sleep(0.005)
            stack.procedure.do(action)
            stack.procedure.wait_until_idle(30)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--config", default=str(ROOT / "config" / "default.yaml"))
    ap.add_argument("--phase", choices=("hunt", "align"), default="hunt",
                    help="hunt: the C-arm swept, a shot half-way (default); align: AP, inlet and teardrop "
                         "accepted first, then the cannula moved by hand with its trajectory live on all three")
    ap.add_argument("--hand-on-gui", action="store_true",
                    help="move the C-arm / cannula from the GUI thread in a processEvents loop (the old method)")
    args = ap.parse_args()
    from engine.bench_latency import hunting_sweep
    from engine.ct.phantom import view_direction, view_target
    from engine.events import PreviewRequestEvent

    app, capp = open_console(args.config, "xg-gui-bench-")
    if capp is None:
        print(json.dumps({"error": "console did not start"}))
        return 1
    c, stack = capp.controller, capp.stack
    stack.procedure.do("select_side", "left")
    if args.phase == "align":
        accept_views(app, stack)
    base = stack.sim_or.aim_carm(view_direction("ap"), view_target("ap"))
    # warm up: the first renders build the DRR layouts, the bone surface arrives and the
    # start-up's objects are frozen out of the collector (console/gui_gc.py); not measured
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.0 or (not getattr(capp, "_gc_frozen", False) and time.monotonic() - t0 < 60):
        app.processEvents()
        time.sleep(0.005)
    asked = []
    stack.engine.subscribe(lambda ev: asked.append(1) if isinstance(ev, PreviewRequestEvent) and not ev.still
                           else None)
    c.block_meter.reset()
    app._xg_gc.longest_ms = 0.0
    v3 = capp.win.view3d
    v3.longest_render_ms, renders0 = 0.0, v3.renders
    cpu0 = time.thread_time()          # the GUI thread's own CPU time (less load-dependent)
    frames0, asked0, overlays0 = c.frames, len(asked), c.overlay_events
    def move(t):
        if args.phase == "align":             # a hand aligning the cannula: a few degrees, a few mm
            stack.sim.place_cannula("left", 35 + 3 * math.sin(1.3 * t), 25 + 3 * math.sin(0.9 * t),
                                    depth=-40 + 10 * math.sin(0.7 * t))
        else:
            stack.sim_or.set_carm(**hunting_sweep(base, t))

    t0 = time.monotonic()
    if args.hand_on_gui:
        next_move = t0
        shot = False
        while (t := time.monotonic() - t0) < args.seconds:
            if time.monotonic() >= next_move:
                move(t)
                next_move += 1 / 60
            if args.phase == "hunt" and not shot and t > args.seconds / 2:
                stack.procedure.do("capture")
                shot = True
            app.processEvents()
            time.sleep(0.002)
    else:
        import threading

        from PySide6.QtCore import QTimer

        done = threading.Event()

        def hand():                           # 60 Hz, as a tracker's poses arrive
            k = 0
            while not done.is_set():
                move(time.monotonic() - t0)
                k += 1
                done.wait(max(0.0, t0 + k / 60 - time.monotonic()))

        th = threading.Thread(target=hand, name="bench-hand", daemon=True)
        th.start()
        if args.phase == "hunt":
            QTimer.singleShot(int(args.seconds * 500), lambda: stack.procedure.do("capture"))
        QTimer.singleShot(int(args.seconds * 1000), app.quit)
        app.exec()
        done.set()
        th.join(2)
    out = {"seconds": args.seconds, "phase": args.phase, "hand": "gui" if args.hand_on_gui else "thread",
           "max_block_ms": c.block_meter.max_block_s * 1e3,
           "overlay_events": c.overlay_events - overlays0,
           "preview_frames": c.frames - frames0, "preview_fps": (c.frames - frames0) / args.seconds,
           "preview_requests_per_s": (len(asked) - asked0) / args.seconds,
           "bridge_coalesced": c.bridge.dropped_stale,
           "gc_longest_ms": app._xg_gc.longest_ms, "gc_passes": app._xg_gc.passes,
           "view3d_frames": v3.renders - renders0, "view3d_longest_ms": v3.longest_render_ms,
           "gui_cpu_share": (time.thread_time() - cpu0) / args.seconds,
           "gui_cpu_ms_per_frame": ((time.thread_time() - cpu0) * 1e3 / (c.frames - frames0)
                                    if c.frames > frames0 else None)}
    close_console(app, capp)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
