"""``python main.py report SESSION_DIR [--json] [--export DIR]``: summary of a recorded session.

Reads the session without changing it (a crashed or still-running session included). Text:
a Table-I-like table; ``--json``: the ``report/1`` object (resources/schemas/report.schema.json);
``--export DIR``: also report.json, report.csv and a self-contained report.html in DIR.
Problems found in the record (a torn or corrupted journal line, a shot the journal missed)
are listed in the report and, for the text form, also as ``warning:`` lines on stderr.
"""

from __future__ import annotations

import json
import sys

from engine.cli import UsageError


def add_arguments(p):
    p.add_argument("session_dir", metavar="SESSION_DIR", help="a session folder (holds session.json)")
    p.add_argument("--json", action="store_true", help="print the report as JSON (schema report/1)")
    p.add_argument("--export", metavar="DIR",
                   help="also write report.json, report.csv and report.html into DIR")


def run(args) -> int:
    from engine.report import build_report, format_text, write_exports
    from engine.session import Session
    from engine.session_store import SessionError

    try:
        session = Session.open(args.session_dir, readonly=True)
    except SessionError as exc:
        raise UsageError(str(exc)) from None
    report = build_report(session, include_patient_identity=args.cfg.report.include_patient_identity)
    if args.export:
        from engine.staged_files import OutputPathError

        try:
            write_exports(report, session, args.export)
        except OutputPathError as exc:
            raise UsageError(f"cannot write the report: {exc}") from None
        except OSError as exc:
            raise UsageError(f"cannot write the report to {args.export} ({exc.strerror or exc})") from None
    if args.json:
        json.dump(report, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(format_text(report))
        for p in report["problems"]:
            sys.stderr.write(f"warning: {p}\n")
    return 0
