"""Benchmark: SIGKILL the autopilots (headless and the console) at random moments; every shot and
decision must be on disk and counted. SIGTERM must close a session cleanly.

    .venv/bin/python bench/autopilot_kill.py [--trials 20] [--modes headless,console] [--seed 0]
        [--config FILE] [--max-s S] [--sigterm 3] [--json bench/out/autopilot_kill.json]

Per mode, one uninterrupted run first measures how long the procedure takes (its session
must read back complete); then each trial starts ``main.py autopilot [--headless] --out DIR``
in a fresh folder, waits until its session exists (``session/session.json``), SIGKILLs it a
random 0–T s later (T: 0.95 of that measured length, or ``--max-s``; runs that finish
before their kill are checked too but do not count as kills), runs ``main.py report DIR/session
--json`` as a user would and checks:

- shots: ``shots_counted == shots_on_disk ==`` the shot folders on disk, and every shot the
  session log says was captured is among them;
- decisions: every accept / reject / supersede / share the session log recorded (the log is
  written after the journal, by other code) is in the report's per-view counts; the report
  may hold more only by the one decision journaled in the instant before the kill;
- resume: the killed session reopened as the console's *Open / resume session* does, closed,
  and read again holds the same shots and decisions and is closed cleanly.

Then ``--sigterm`` SIGTERM trials each of the console autopilot, the console itself
(``main.py``, the demo) and ``record``: the process must exit within 60 s and its journal's
last record must be ``closed`` (read from the file, not through the session code).
The console modes need a display: without one the script re-runs itself under ``xvfb-run``.
The default config is the demo's with the 2 mm phantom and 384² shots (as the e2e tests).
Exit 1 on any failure. ``kill_trial`` is also used by tests/e2e/test_autopilot_headless.py.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_EVENT = re.compile(r" INFO (shot_\w+|view_retaken): side=(\w+) view=(\w+) shot=(\d+)")
_SIDE = re.compile(r" INFO side_selected: side=(\w+)")


def shot_folders(session: Path) -> int:
    """Shot folders on disk, counted independently of the session code."""
    d = session / "shots"
    return sum(1 for p in d.iterdir() if p.is_dir() and p.name.isdigit()) if d.is_dir() else 0


def report_cli(session: Path, config=None) -> dict:
    """``python main.py report SESSION --json``; AssertionError unless it exits 0."""
    cmd = [sys.executable, str(ROOT / "main.py")] + (["--config", str(config)] if config else [])
    r = subprocess.run(cmd + ["report", str(session), "--json"], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    return json.loads(r.stdout)


def logged(session: Path) -> tuple[Counter, set[str], set[str]]:
    """From the session log: ``(side, view, accepted|rejected)`` counts as the report counts
    them (a shared shot counts as accepted on the other side, a superseded one as rejected),
    the ids of the shots it says were captured, and the sides it says were selected."""
    counts, captured, sides = Counter(), set(), set()
    log = session / "session.log"
    for line in (log.read_text(encoding="utf-8", errors="replace").splitlines() if log.exists() else []):
        if m := _SIDE.search(line):
            sides.add(m.group(1))
        m = _EVENT.search(line)
        if not m:
            continue
        kind, side, view, shot = m.groups()
        if kind == "shot_captured":
            captured.add(shot)
        elif kind in ("shot_accepted", "shot_shared"):
            counts[(side, view, "accepted")] += 1
        elif kind in ("shot_rejected", "shot_superseded"):
            counts[(side, view, "rejected")] += 1
    return counts, captured, sides


def reported(rep: dict) -> Counter:
    out = Counter()
    for side, s in rep["sides"].items():
        for view, c in s["views"].items():
            for what in ("accepted", "rejected"):
                if c[what]:
                    out[(side, view, what)] = c[what]
    return out


def check_session(session: Path, config=None) -> dict:
    """The checks after a kill (see the module doc); AssertionError on a loss."""
    on_disk = shot_folders(session)
    rep = report_cli(session, config)
    assert rep["shots_on_disk"] == on_disk, (rep["shots_on_disk"], on_disk)
    assert rep["shots_counted"] == on_disk, (rep["shots_counted"], on_disk, rep["problems"])
    bad = [p for p in rep["problems"] if "incomplete last line" not in p and "not in the journal" not in p]
    assert not bad, bad
    seen, captured, sides = logged(session)
    assert sides <= set(rep["sides"]), f"sides the log saw selected are not in the report: {sides - set(rep['sides'])}"
    for key in [k for k in seen if k[0] not in rep["sides"]]:
        del seen[key]           # a shot shared to a side not begun yet: the report lists no such side
    ids = {p.name for p in (session / "shots").iterdir()} if (session / "shots").is_dir() else set()
    assert captured <= ids, f"shots the log saw captured are not on disk: {sorted(captured - ids)}"
    have = reported(rep)
    lost = {k: v - have[k] for k, v in seen.items() if v > have[k]}
    assert not lost, f"decisions the log recorded are not in the report: {lost}"
    extra = sum((have - seen).values())
    assert extra <= 2, f"the report holds {extra} decisions the log never saw (one decision at most)"
    return {"shots": on_disk, "decisions_logged": sum(seen.values()), "decisions_reported": sum(have.values()),
            "problems": rep["problems"], "sides": sorted(rep["sides"]), "closed_cleanly":
            rep["session"].get("closed_cleanly")}


_RESUME = ("import sys; from engine.config import load_config; from engine.session import Session; "
           "Session.open(sys.argv[1], load_config(sys.argv[2])).close()")


def resume_and_check(session: Path, config, before: dict) -> dict:
    """Resume the killed session as the console's *Open / resume session* does (a fresh
    process: replay, repair, journal ``resumed``), close it, and read it again: the same shots
    and decisions, now closed cleanly."""
    r = subprocess.run([sys.executable, "-c", _RESUME, str(session), str(config or ROOT / "config" / "default.yaml")],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, ("resume failed", r.stderr[-2000:])
    after = report_cli(session, config)
    assert after["shots_counted"] == after["shots_on_disk"] == shot_folders(session) == before["shots"], \
        ("after resume", after["shots_counted"], after["shots_on_disk"], before["shots"])
    assert sum(reported(after).values()) == before["decisions_reported"], "decisions changed on resume"
    assert after["session"].get("closed_cleanly"), "the resumed session did not close cleanly"
    return {"resumed": True}


def autopilot_cmd(out: Path, config, sides: str, seed: int, console: bool) -> list[str]:
    cmd = [sys.executable, str(ROOT / "main.py")] + (["--config", str(config)] if config else [])
    return cmd + ["autopilot"] + ([] if console else ["--headless"]) + ["--out", str(out), "--sides", sides,
                                                                        "--seed", str(seed)]


def wait_for(path: Path, proc, timeout_s: float = 180.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists() and proc.poll() is None:
        if time.monotonic() > deadline:
            raise AssertionError(f"{path.name} did not appear within {timeout_s:g} s")
        time.sleep(0.01)


def kill_trial(out: Path, rng: random.Random, config=None, min_s: float = 0.0, max_s: float = 25.0,
               sides: str = "left,right", console: bool = False, resume: bool = True) -> dict:
    """Run an autopilot into ``out`` (a fresh folder), SIGKILL it ``min_s``-``max_s`` s after
    its session exists, check the session, resume it and check again. Returns the figures;
    AssertionError on a loss."""
    cmd = autopilot_cmd(out, config, sides, rng.randrange(1000), console)
    delay = rng.uniform(min_s, max_s)
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    finished = False
    try:
        wait_for(out / "session" / "session.json", proc)
        time.sleep(delay)
        finished = proc.poll() is not None
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=120)
        err = proc.stderr.read()
        proc.stderr.close()
    if finished:
        assert proc.returncode == 0, (proc.returncode, err[-2000:])
    r = check_session(out / "session", config)
    if not finished and resume:
        r.update(resume_and_check(out / "session", config, r))
    return {"delay_s": round(delay, 2), "killed": not finished, **r}


def full_run(out: Path, config, console: bool) -> float:
    """One uninterrupted autopilot run: its wall time from the session's creation (s)."""
    proc = subprocess.Popen(autopilot_cmd(out, config, "left,right", 0, console), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)
    wait_for(out / "session" / "session.json", proc)
    t0 = time.monotonic()
    err = proc.communicate(timeout=1800)[1]
    assert proc.returncode == 0, (proc.returncode, err[-2000:])
    r = check_session(out / "session", config)
    assert r["closed_cleanly"], "a finished run did not close its session"
    return time.monotonic() - t0


def journal_last(session: Path) -> str | None:
    """The type of the journal's last complete record, read from the file itself."""
    j = session / "journal.jsonl"
    lines = [ln for ln in (j.read_text(encoding="utf-8").splitlines() if j.exists() else []) if ln.strip()]
    try:
        return json.loads(lines[-1])["type"] if lines else None
    except (ValueError, KeyError):
        return "torn"


def sigterm_trial(kind: str, folder: Path, rng: random.Random, config) -> dict:
    """SIGTERM ``kind`` (console_autopilot | console | record) at a random moment after its
    session exists; it must exit within 60 s with the journal's last record ``closed``."""
    base = [sys.executable, str(ROOT / "main.py"), "--config", str(config)]
    if kind == "console_autopilot":
        cmd, session = autopilot_cmd(folder, config, "left,right", rng.randrange(1000), True), folder / "session"
    elif kind == "record":
        cmd, session = base + ["record", "--seconds", "3600", "--out", str(folder)], folder
    else:
        cmd, session = base, None
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        if session is None:                         # the console: a new folder under session.folder
            deadline = time.monotonic() + 180
            while not list(folder.glob("*/session.json")) and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)
            found = list(folder.glob("*/session.json"))
            assert found, "the console made no session"
            session = found[0].parent
        else:
            wait_for(session / "session.json", proc)
        delay = rng.uniform(0.5, 20.0)
        time.sleep(delay)
        assert proc.poll() is None, f"{kind} ended by itself ({proc.returncode})"
        t0 = time.monotonic()
        os.kill(proc.pid, signal.SIGTERM)
        proc.wait(timeout=60)
        exit_s = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
        err = proc.stderr.read()
        proc.stderr.close()
    last = journal_last(session)
    assert last == "closed", f"{kind}: journal ends with {last!r} after SIGTERM (exit {proc.returncode})"
    r = check_session(session, config)
    assert r["closed_cleanly"], f"{kind}: report says not closed cleanly"
    return {"kind": kind, "delay_s": round(delay, 2), "exit_s": round(exit_s, 2), "returncode": proc.returncode,
            "stderr_tail": err.strip().splitlines()[-1:] if err.strip() else [], "shots": r["shots"]}


def fast_config(folder: Path) -> Path:
    """The demo config with the 2 mm phantom and 384² shots, sessions under ``folder``."""
    sys.path.insert(0, str(ROOT / "tests" / "e2e"))
    from conftest import write_demo_config

    return write_demo_config(folder / "fast.yaml", **{"ct.phantom_voxel_mm": 2.0, "xray.image_px": 384,
                                                      "session.folder": str(folder / "sessions"),
                                                      "session.min_free_gb": 0.0})


def _ensure_display(argv) -> int | None:
    if os.environ.get("DISPLAY") or os.environ.get("XG_NO_REEXEC"):
        return None
    if shutil.which("xvfb-run") is None:
        sys.stderr.write("error: the console modes need a display or xvfb-run\n")
        return 2
    env = {**os.environ, "XG_NO_REEXEC": "1"}
    return subprocess.call(["xvfb-run", "-a", "-s", "-screen 0 1920x1080x24", sys.executable, __file__] + argv,
                           env=env)


def run_mode(mode: str, a, rng, tmp: Path, config) -> dict:
    console = mode == "console"
    t_run = full_run(tmp / f"{mode}-full", config, console)
    max_s = a.max_s or 0.95 * t_run
    print(f"{mode}: an uninterrupted run takes {t_run:.0f} s; {a.trials} kills within 0-{max_s:.0f} s", flush=True)
    trials, failures = [], []
    i = 0
    while sum(t["killed"] for t in trials) + len(failures) < a.trials and i < 2 * a.trials:   # runs that finish first
        i += 1
        try:
            r = kill_trial(tmp / f"{mode}-{i}", rng, config, 0.0, max_s, console=console)
        except AssertionError as exc:
            failures.append(f"trial {i}: {exc}")
            print(f"{mode} trial {i}: FAILED {exc}", flush=True)
            continue
        trials.append(r)
        print(f"{mode} trial {i}: {'killed' if r['killed'] else 'finished'} after {r['delay_s']:.1f} s, "
              f"{r['shots']} shots on disk, all counted; {r['decisions_logged']} decisions logged, "
              f"{r['decisions_reported']} reported" + (f" ({'; '.join(r['problems'])})" if r["problems"] else ""),
              flush=True)
    killed = [t for t in trials if t["killed"]]
    return {"mode": mode, "full_run_s": round(t_run, 1), "max_delay_s": round(max_s, 1), "trials": i,
            "killed": len(killed), "finished": len(trials) - len(killed), "failed": len(failures),
            "resumed": sum(bool(t.get("resumed")) for t in trials),
            "shots_on_disk": sum(t["shots"] for t in trials),
            "decisions_logged": sum(t["decisions_logged"] for t in trials),
            "decisions_reported": sum(t["decisions_reported"] for t in trials),
            "torn_journal_lines": sum(any("incomplete last line" in p for p in t["problems"]) for t in trials),
            "shots_not_yet_journaled": sum(any("not in the journal" in p for p in t["problems"]) for t in trials),
            "failures": failures, "details": trials}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(description="SIGKILL trials of the autopilots, SIGTERM trials")
    ap.add_argument("--trials", type=int, default=20, help="kills per mode (runs that finish first do not count)")
    ap.add_argument("--modes", default="headless,console")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", type=Path, help="settings file (default: the demo's, 2 mm phantom, 384² shots)")
    ap.add_argument("--max-s", type=float, help="latest kill after the session exists (default: 0.95 of a full run)")
    ap.add_argument("--sigterm", type=int, default=3, help="SIGTERM trials of each kind (0: none)")
    ap.add_argument("--json", type=Path, help="write the results here (e.g. bench/out/autopilot_kill.json)")
    a = ap.parse_args(argv)
    modes = [m.strip() for m in a.modes.split(",") if m.strip()]
    if ("console" in modes or a.sigterm) and (rc := _ensure_display(argv)) is not None:
        return rc
    rng = random.Random(a.seed)
    tmp = Path(tempfile.mkdtemp(prefix="autopilot-kill-"))
    t0 = time.monotonic()
    doc = {"schema": "autopilot_kill/1", "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "command": "bench/autopilot_kill.py " + " ".join(argv), "modes": [], "sigterm": []}
    try:
        config = a.config or fast_config(tmp)
        for mode in modes:
            doc["modes"].append(run_mode(mode, a, rng, tmp, config))
        for kind in ("console_autopilot", "console", "record") if a.sigterm else ():
            for i in range(a.sigterm):
                folder = tmp / f"term-{kind}-{i}"
                config_i = config
                if kind == "console":                   # its sessions go to a folder of their own
                    folder.mkdir(parents=True)
                    config_i = fast_config(folder)
                try:
                    r = sigterm_trial(kind, folder / "sessions" if kind == "console" else folder, rng, config_i)
                except AssertionError as exc:
                    r = {"kind": kind, "failed": str(exc)}
                doc["sigterm"].append(r)
                print(f"SIGTERM {kind} {i + 1}: " + (f"FAILED {r['failed']}" if "failed" in r else
                      f"after {r['delay_s']:.1f} s: exited {r['returncode']} in {r['exit_s']:.1f} s, journal "
                      f"closed, {r['shots']} shots counted"), flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    doc["seconds"] = round(time.monotonic() - t0, 1)
    doc["passed"] = not any(m["failures"] for m in doc["modes"]) and not any("failed" in r for r in doc["sigterm"])
    for m in doc["modes"]:
        print(f"{m['mode']}: {m['trials']} trials ({m['killed']} killed, {m['finished']} finished), {m['failed']} "
              f"failed; {m['shots_on_disk']} shots on disk, all counted; {m['decisions_logged']} decisions "
              f"logged, all in the reports", flush=True)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.with_suffix(".tmp").write_text(json.dumps(doc, indent=1))
        a.json.with_suffix(".tmp").replace(a.json)
    return 0 if doc["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
