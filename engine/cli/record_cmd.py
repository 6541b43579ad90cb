"""``python main.py [--config CFG] record --seconds N --out DIR [--json]``: a session without the console.

What a lab runs to check its wiring before a procedure (and what CI uses to test the
real-input paths): the engine and the procedure, no Qt, on the configured tracking source
(``tracking.source``: ``igtl://`` PLUS/Slicer, ``replay:``, ``sim``) and X-ray source
(``xray.source``: a C-arm's DICOM export folder, a frame grabber, OpenIGTLink IMAGE). For
N seconds — or until SIGINT / SIGTERM, which close the session cleanly — every X-ray that
arrives is stored as a shot in the session at DIR with the poses of its exposure (DESIGN.md
"Time"), its ``K`` and its detector-frame image. No side is selected: the shots count
under no side's views. Prints a summary, or with ``--json`` the ``record/1`` object
(``resources/schemas/record.schema.json``): the shots in arrival order and the markers as
``track/1`` reports them. No patient identity is printed (it stays in DIR).
Exit 0 when the time is up (or on a signal); 2 for bad input (config, a folder that is
not empty, an unreachable X-ray source).
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from pathlib import Path

from engine.cli import UsageError, non_negative


def add_arguments(p):
    p.add_argument("--seconds", type=non_negative, required=True, metavar="N",
                   help="how long to record (SIGINT / SIGTERM end it earlier, cleanly)")
    p.add_argument("--out", required=True, metavar="DIR", help="the session folder (new or empty)")
    p.add_argument("--json", action="store_true", help="print the record/1 object")


def _shots(session) -> list[dict]:
    """The stored shots, in arrival order, as record/1 lists them."""
    from engine.session_store import list_shot_ids, read_meta

    out = []
    for sid in list_shot_ids(session.shots_dir):
        m = read_meta(session.shots_dir, sid)
        flags = [k for k, on in (m.get("flags") or {}).items() if on]
        if m.get("T_P_source") is None:
            flags.append("no_pose")
        src = m.get("source") or {}
        out.append({"shot_id": sid, "flags": flags, "width": m["width"], "height": m["height"], "K": m["K"],
                    "T_P_source": m.get("T_P_source"),
                    "image": str(session.shots_dir / sid / m["image"]["file"]),
                    "t_exposure": (m.get("timestamps") or {}).get("exposure"),
                    "source": src.get("file_tag") or src.get("device"),
                    "warnings": list(src.get("warnings") or [])})
    return out


def _stop_on_signals(stop: threading.Event):
    """SIGINT and SIGTERM set ``stop`` (the session then closes as after the time is up)."""
    previous = {}
    for s in (signal.SIGINT, signal.SIGTERM):
        previous[s] = signal.signal(s, lambda *_: stop.set())
    return lambda: [signal.signal(s, h) for s, h in previous.items()]


def run(args) -> int:
    from engine.cli.track_cmd import marker_report, source_report
    from engine.session_store import SessionError
    from engine.stack import build_stack
    from engine.tracking import SourceSpecError
    from engine.xray.source import XRaySourceError

    cfg = args.cfg
    out = Path(args.out).expanduser()
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"--out {out} exists and is not an empty folder")
    if not out.parent.is_dir():
        raise UsageError(f"--out: folder does not exist: {out.parent}")
    if cfg.xray.source == "dicom" and not (cfg.xray.dicom.folder and cfg.resolve(cfg.xray.dicom.folder).is_dir()):
        raise UsageError(f"xray.dicom.folder {cfg.xray.dicom.folder!r} is not a folder: nothing to watch")
    try:
        stack = build_stack(cfg, out)
    except (SessionError, SourceSpecError) as exc:
        raise UsageError(str(exc)) from None
    stop = threading.Event()
    restore = _stop_on_signals(stop)
    t0 = time.monotonic()
    try:
        try:
            stack.start()
        except XRaySourceError as exc:
            raise UsageError(str(exc)) from None
        sys.stderr.write(f"recording for {args.seconds:g} s into {out} (Ctrl+C or SIGTERM ends it cleanly)\n")
        sys.stderr.flush()
        stop.wait(args.seconds)
        elapsed = time.monotonic() - t0
        stack.procedure.wait_until_idle(5.0)
        markers = marker_report(stack.tracking.stats(), stack.engine.states, elapsed)
        health = source_report(stack.tracking)
        xstats = stack.xray.stats()
    finally:
        stack.stop()
        restore()
    doc = {"schema": "record/1", "session": str(out), "seconds": round(elapsed, 3),
           "interrupted": stop.is_set(), "tracking_source": cfg.tracking.source, "xray_source": cfg.xray.source,
           "shots": _shots(stack.session), "markers": markers, **health,
           "xray": {"images": xstats.images, "rejected": xstats.rejected, "last_error": xstats.last_error}}
    if args.json:
        json.dump(doc, sys.stdout)
        sys.stdout.write("\n")
        return 0
    print(f"recorded {len(doc['shots'])} shot(s) in {doc['seconds']:.1f} s into {out}"
          f"{' (interrupted)' if doc['interrupted'] else ''}")
    for s in doc["shots"]:
        print(f"  shot {s['shot_id']}: {s['width']}x{s['height']}, f = {s['K'][0][0]:.1f} px, "
              f"{'flags ' + ', '.join(s['flags']) if s['flags'] else 'pose ok'}")
    for name, r in markers.items():
        print(f"  {name}: {r['state']}, {r['rate_hz']:.1f} Hz, {r['rejected']} rejected, "
              f"{r['stale_periods']} stale periods")
    c = doc["clock"]
    if c.get("timestamps") == "sender":
        print(f"  tracker clock offset {c['offset_s']:+.3f} s, jitter p95 {c['jitter_ms']:.1f} ms")
    if xstats.rejected:
        print(f"  {xstats.rejected} X-ray input(s) rejected; last: {xstats.last_error}")
    return 0
