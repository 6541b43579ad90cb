"""Tracking-frame-to-preview latency with the simulated OR moving the C-arm (bench only).

A driver thread sweeps the C-arm (:func:`hunting_sweep`: orbital and angular, like an
assistant swinging it to a view) and updates it at 60 Hz; the engine renders previews
latest-wins. For every preview event: latency = the event's publication time − the
acquisition time of the tracking frame it was rendered for (both on the monotonic clock the
simulated OR stamps samples with). Reported: p50/p95/max, frames per second while moving,
the frames the motion asked for per second (``requests_per_s``: the engine asks for a new
frame only once the image moved a preview pixel), and p95 of the first and last quarter of
the run (growth = a queue building up).
"""

from __future__ import annotations

import threading
import time

import numpy as np


SWEEP_ORBITAL_DEG_S, SWEEP_ANGULAR_DEG_S = 25.0, 15.0


def _triangle(t: float, amplitude: float, rate: float) -> float:
    """−amplitude … +amplitude and back at a constant ``rate`` (units/s), 0 at t = 0."""
    return abs((rate * t + amplitude) % (4 * amplitude) - 2 * amplitude) - amplitude


def hunting_sweep(base, t: float) -> dict:
    """The C-arm joints ``t`` s into a sweep about ``base`` (a ``CarmJoints``): ±10° orbital
    at 25°/s and ±12° angular at 15°/s, at constant speed. Fast enough that the image moves
    more than one preview pixel (the engine's re-render tolerance) between 60 Hz updates, so
    nearly every update asks for a frame: the rate measured is the renderer's, not the motion's
    (a slow sinusoid asked for ~27 frames/s and capped the measured rate there)."""
    return dict(orbital=base.orbital + _triangle(t, 10.0, SWEEP_ORBITAL_DEG_S),
                angular=base.angular + _triangle(t, 12.0, SWEEP_ANGULAR_DEG_S),
                lift=base.lift, wigwag=base.wigwag, inout=base.inout)


def measure_preview_latency(cfg, seconds: float = 20.0, ct=None) -> dict:
    """Run the stack for ``seconds`` with a moving C-arm; returns the latency figures (ms)."""
    from engine.ct.phantom import view_direction, view_target
    from engine.events import PreviewFrameEvent, PreviewRequestEvent
    from engine.stack import build_stack

    import tempfile

    with tempfile.TemporaryDirectory(prefix="xg-bench-") as tmp:
        import dataclasses

        cfg = dataclasses.replace(cfg, session=dataclasses.replace(cfg.session, folder=tmp, min_free_gb=0.0))
        stack = build_stack(cfg, ct=ct)
        lat, stamps, asked = [], [], []

        def on_event(ev):
            if isinstance(ev, PreviewFrameEvent):
                now = time.monotonic()
                lat.append((now, (now - ev.t_tracking) * 1e3, ev.still))
            elif isinstance(ev, PreviewRequestEvent) and not ev.still:
                asked.append(time.monotonic())

        stack.engine.subscribe(on_event)
        stack.start()
        sim = stack.sim_or
        base = sim.aim_carm(view_direction("ap"), view_target("ap"))
        stop = threading.Event()

        def drive():
            t0 = time.monotonic()
            while not stop.is_set():
                t = time.monotonic() - t0
                sim.set_carm(**hunting_sweep(base, t))          # 60 Hz updates
                stamps.append(t)
                time.sleep(1 / 60)

        th = threading.Thread(target=drive, name="bench-carm-driver", daemon=True)
        warm_until = time.monotonic() + 3.0          # first renders build the volume layouts
        th.start()
        time.sleep(3.0 + seconds)
        stop.set()
        th.join(2)
        stack.stop()
    moving = [(t, ms) for t, ms, still in lat if t >= warm_until and not still]
    if len(moving) < 4:
        return {"seconds": seconds, "frames": len(moving), "error": "too few preview frames"}
    ts = np.array([t for t, _ in moving])
    ms = np.array([m for _, m in moving])
    q = len(ms) // 4
    n_asked = sum(1 for t in asked if ts[0] <= t <= ts[-1])
    return {"seconds": seconds, "frames": int(len(ms)), "fps_moving": float(len(ms) / (ts[-1] - ts[0])),
            "requests_per_s": float(n_asked / (ts[-1] - ts[0])),
            "latency_ms_p50": float(np.percentile(ms, 50)), "latency_ms_p95": float(np.percentile(ms, 95)),
            "latency_ms_max": float(ms.max()),
            "latency_ms_p95_first_quarter": float(np.percentile(ms[:q], 95)),
            "latency_ms_p95_last_quarter": float(np.percentile(ms[-q:], 95)),
            "carm_updates_hz": float(len(stamps) / max(1e-9, seconds + 3.0))}
