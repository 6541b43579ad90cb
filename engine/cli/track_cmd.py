"""``python main.py track --source SPEC --seconds N [--json]``: a tracking source's health.

Connects to ``sim``, ``igtl://HOST:PORT`` or ``replay:FILE`` (default: the config's
``tracking.source``), listens for N seconds of real time and prints, per marker (device
name): update rate, valid / not-visible / rejected counts, stale periods (no update for
``tracking.stale_after_s``), lost periods (reported not visible) and the p95 latency where
the source gives timestamps, and how the tracker's own clock maps onto ours (offset, jitter:
DESIGN.md "Time"), and the device names it ignored. ``--json`` prints one object (schema ``track/1``,
``resources/schemas/track.schema.json``). ``--record FILE`` also writes what arrived as a
recording that ``replay:FILE`` plays back. Exit 0 once the time is up, whatever arrived.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from engine.cli import UsageError

POLL_S = 0.01


def add_arguments(p):
    p.add_argument("--source", default=None, metavar="SPEC",
                   help="sim | igtl://HOST:PORT | replay:FILE (default: the config's tracking.source)")
    p.add_argument("--seconds", type=float, default=5.0, metavar="N", help="how long to listen (default 5)")
    p.add_argument("--record", default=None, metavar="FILE", help="also record the samples (JSON lines)")
    p.add_argument("--json", action="store_true", help="print the report as JSON (schema track/1)")


def marker_report(stats, states, elapsed: float) -> dict:
    """track/1's ``markers`` part: per device name, from a source's counters and the watchdog."""
    snap = states.snapshot()
    out = {}
    for name in sorted(set(snap) | set(stats.markers)):
        c = stats.markers.get(name)
        st = snap.get(name)
        received = c.received if c else 0
        lat = states.latency_p95_s(name)
        out[name] = {
            "rate_hz": round(received / elapsed, 3) if elapsed > 0 else 0.0,
            "received": received, "invalid": c.invalid if c else 0, "rejected": c.rejected if c else 0,
            "stale_periods": st.stale_periods if st else 0, "lost_periods": st.lost_periods if st else 0,
            "latency_ms_p95": None if lat is None else round(lat * 1000.0, 3),
            "state": st.state if st else "lost",
        }
    return out


def source_report(source) -> dict:
    """The source's own health besides the markers: its clock mapping, ignored devices."""
    clock = source.clock_status()
    return {"clock": clock.as_dict() if clock is not None else {"timestamps": "console"},
            "unknown_devices": list(source.unknown_devices)}


def collect(source, seconds: float, stale_after_s: float, expected=(), clock=time.monotonic,
            sleep=time.sleep) -> dict:
    """Run ``source`` for ``seconds`` of ``clock`` and return the report's ``markers`` part
    plus the source's other counters. The source is started and always stopped."""
    from engine.tracking.state import MarkerStates

    states = MarkerStates(expected, stale_after_s, clock=clock)
    t0 = clock()
    source.start()
    try:
        while clock() - t0 < seconds:
            states.update(source.poll())
            sleep(POLL_S)
        elapsed = clock() - t0
        states.update(source.poll())
    finally:
        source.stop()
    stats = source.stats()
    return {"seconds": round(elapsed, 3), "markers": marker_report(stats, states, elapsed),
            "rejected": stats.rejected, "overflows": stats.overflows, "counters": dict(stats.extra),
            **source_report(source)}


def run(args) -> int:
    from engine.tracking import SourceSpecError, open_source

    cfg = args.cfg
    if not (0 < args.seconds <= 86400):
        raise UsageError(f"--seconds must be within 0..86400, got {args.seconds:g}")
    spec = args.source or cfg.tracking.source
    try:
        source = open_source(spec, cfg, relative_to=Path.cwd())
    except SourceSpecError as exc:
        raise UsageError(str(exc)) from None
    if args.record:
        from engine.tracking.recording import RecordingSource

        rec = Path(args.record)
        if not rec.parent.exists():
            raise UsageError(f"folder does not exist: {rec.parent}")
        source = RecordingSource(source, rec)
    m = cfg.markers
    report = collect(source, args.seconds, cfg.tracking.stale_after_s, expected=(m.carm, m.patient, m.tool))
    out = {"schema": "track/1", "source": spec, **report}
    rc = _no_data(out, spec)
    if args.json:
        json.dump(out, sys.stdout)
        sys.stdout.write("\n")
        return rc
    print(f"source {spec}: {out['seconds']:.1f} s, {out['rejected']} unattributed rejected messages, "
          f"{out['overflows']} queue overflows")
    c = out["clock"]
    if c.get("timestamps") == "sender":
        print(f"tracker clock: ours = its + {c['offset_s']:.6f} s (running minimum of receive - send), "
              f"jitter p95 {c['jitter_ms']:.1f} ms, {c['clock_steps']} clock steps")
    elif c.get("timestamps") == "receive":
        print("tracker clock: it sends no timestamps; arrival times used")
    if out["unknown_devices"]:
        print("ignored devices (not configured markers): " + ", ".join(out["unknown_devices"]))
    print(f"{'marker':<24}{'state':>7}{'rate Hz':>9}{'valid':>8}{'invis':>7}{'reject':>8}"
          f"{'stale':>7}{'lost':>6}{'p95 ms':>9}")
    for name, r in out["markers"].items():
        lat = "-" if r["latency_ms_p95"] is None else f"{r['latency_ms_p95']:.1f}"
        print(f"{name:<24}{r['state']:>7}{r['rate_hz']:>9.1f}{r['received']:>8}{r['invalid']:>7}"
              f"{r['rejected']:>8}{r['stale_periods']:>7}{r['lost_periods']:>6}{lat:>9}")
    return rc


def _no_data(out: dict, spec: str) -> int:
    """Exit code 2 with one line on stderr when not one valid pose arrived (wrong address,
    tracker off, nothing sending): the first thing an engineer must see."""
    if any(r.get("received", 0) > 0 for r in out["markers"].values()):
        return 0
    counters = out.get("counters") or {}
    fails = counters.get("connect_failures", 0)
    why = f"; {fails} connection attempts failed" if fails else ""
    last = counters.get("last_error") or ""
    sys.stderr.write(f"error: no tracking data from {spec} in {out['seconds']:.1f} s{why}"
                     f"{f' ({last})' if last else ''}\n")
    return 2
