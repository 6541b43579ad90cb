"""``python main.py autopilot --headless --out DIR [--sides left,right] [--seed N] [--json]``:
a whole simulated procedure, both sides, without Qt.

The simulated OR's assistant hunts each standard view with imperfect C-arm moves guided by
the still DRR preview; shots are accepted or rejected by the view criteria of
``engine/autopilot/criteria.py``; the cannula is aligned on the accepted shots' overlays,
drilled and verified (``engine/autopilot/script.py``). Before the procedure the lab set-up runs
in the simulated OR as a lab would (``engine/autopilot/calibration_run.py``: 9 calibration
shots of the C-arm phantom, the cannula pivoted and spun in its divot, the CT registered to
its reference frame) and its results are used; its errors, and theirs against the simulated
truth, go to autopilot.json's ``setup`` and ``DIR/calibration/*.yaml``; ``--skip-setup``
leaves it out (headless; the console autopilot always runs it). Time is simulated (seeded durations
of moves, looks and drilling), so the report's phase times look like a procedure while the
run takes about a minute. Writes ``DIR/session/`` (the session), ``DIR/report.json``
(``report/1``) and ``DIR/autopilot.json`` (every decision); prints the Table-I-like report,
or with ``--json`` the ``autopilot/1`` object (resources/schemas/autopilot.schema.json)
with the report inside. Exit 0 when the procedure finished; 2 for bad arguments or a
config that is not the simulated OR; 1 when the simulated procedure could not finish (one
line; the session and report are kept). Without ``--headless`` the console runs it (with
screenshots); that part belongs to the console.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from engine.cli import UsageError, seed

SIDES = ("left", "right")


def add_arguments(p):
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (session/, report.json)")
    p.add_argument("--headless", action="store_true", help="run on the engine alone, no Qt, no screenshots")
    p.add_argument("--sides", default="left,right", metavar="SIDES",
                   help="comma-separated sides in the order done (default: left,right)")
    p.add_argument("--seed", type=seed, default=0, metavar="N", help="seed of the simulated people (default 0)")
    p.add_argument("--json", action="store_true", help="print the autopilot/1 object instead of the table")
    p.add_argument("--skip-setup", action="store_true",
                   help="headless: skip the lab set-up before the procedure (C-arm calibration, cannula "
                        "pivot/spin, CT-marker registration); the config's values are used as they are")


def parse_sides(text: str) -> tuple[str, ...]:
    """``"left,right"`` -> ("left", "right"); UsageError for an unknown, repeated or no side."""
    sides = tuple(s.strip() for s in text.split(","))
    bad = [s for s in sides if s not in SIDES]
    if bad or not sides:
        raise UsageError(f"--sides: unknown side {bad[0]!r} (sides are left, right)" if bad and bad[0]
                         else "--sides: give left, right or both, comma-separated")
    if len(set(sides)) != len(sides):
        raise UsageError(f"--sides: {text!r} names a side twice")
    return sides


def run(args) -> int:
    from engine.autopilot.calibration_truth import format_setup, format_xray_registration
    from engine.autopilot.runner import AutopilotSetupError, check_config, check_out, run_headless
    from engine.report import format_text

    sides = parse_sides(args.sides)
    if not args.headless:
        raise UsageError("the console autopilot is not available yet: add --headless")
    out = Path(args.out).expanduser()
    try:
        check_config(args.cfg)
        check_out(out)
        result = run_headless(args.cfg, out, sides, args.seed, calibrate=not args.skip_setup)
    except AutopilotSetupError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        json.dump({**result.summary, "report": result.report}, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(format_text(result.report))
        if result.summary.get("setup"):
            sys.stdout.write("\n" + format_setup(result.summary["setup"]))
        if result.summary.get("registration_xray"):
            sys.stdout.write(format_xray_registration(result.summary["registration_xray"]))
        sys.stdout.write(f"\nsimulated {result.summary['simulated_s']:.0f} s in {result.summary['wall_s']:.1f} s; "
                         f"files in {out}\n")
    if result.error:
        sys.stderr.write(f"error: the simulated procedure stopped: {result.error} (session kept in "
                         f"{out / 'session'})\n")
        return 1
    return 0
