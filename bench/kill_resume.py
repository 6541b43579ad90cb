"""Benchmark: SIGKILL a session writer at random moments, resume, repeat; nothing may be lost.

    .venv/bin/python bench/kill_resume.py [--trials 20] [--seed 0] [--keep DIR] [--json bench/out/kill_resume.json]

Each trial resumes the same session (so resuming is killed too), kills the writer a random
0.05-0.8 s after it is ready, and checks that the session reads with every shot folder on
disk counted (``report``'s ``shots_counted == shots_on_disk``). At the end the report is read
through ``python main.py report DIR --json`` as a user would. Exit 1 on any failure.
``--json`` also writes the figures there (``main.py bench --full`` reads the latest).
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import sys
import tempfile
import time
from pathlib import Path

from session_writer import kill_trial, report_cli, shot_folders


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="kill/resume trials of a session writer")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", type=Path, help="write the session here and keep it")
    ap.add_argument("--json", type=Path, help="write the results here (e.g. bench/out/kill_resume.json)")
    a = ap.parse_args(argv)
    rng = random.Random(a.seed)
    tmp = None if a.keep else Path(tempfile.mkdtemp(prefix="kill-resume-"))
    folder = a.keep or tmp / "session"
    failures, torn, orphans = 0, 0, 0
    t0 = time.monotonic()
    try:
        for i in range(a.trials):
            try:
                r = kill_trial(folder, rng, 0.05, 0.8)
            except AssertionError as exc:
                failures += 1
                print(f"trial {i + 1}: FAILED {exc}")
                continue
            torn += any("incomplete last line" in p for p in r["problems"])
            orphans += any("not in the journal" in p for p in r["problems"])
            print(f"trial {i + 1}: ok, {r['shots']} shots on disk, all counted"
                  + (f" ({'; '.join(r['problems'])})" if r["problems"] else ""))
        rep = report_cli(folder)
        ok_cli = rep["shots_counted"] == rep["shots_on_disk"] == shot_folders(folder)
        failures += not ok_cli
        print(f"{a.trials} trials in {time.monotonic() - t0:.1f} s: {failures} failed; "
              f"kills that left a torn journal line: {torn}, a shot not yet journaled: {orphans}; "
              f"report CLI counts {rep['shots_counted']} of {rep['shots_on_disk']} shots on disk")
        if a.json:
            doc = {"schema": "kill_resume/1", "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                   "command": "bench/kill_resume.py " + " ".join(sys.argv[1:] if argv is None else argv),
                   "trials": a.trials, "failed": failures, "torn_journal_lines": torn,
                   "shots_not_yet_journaled": orphans, "shots_counted": rep["shots_counted"],
                   "shots_on_disk": rep["shots_on_disk"], "seconds": round(time.monotonic() - t0, 1)}
            a.json.parent.mkdir(parents=True, exist_ok=True)
            a.json.with_suffix(".tmp").write_text(json.dumps(doc, indent=1))
            a.json.with_suffix(".tmp").replace(a.json)
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
