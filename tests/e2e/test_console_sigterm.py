"""SIGTERM (a service manager, ``kill``, a logout) closes the console's session cleanly: the
journal's last record is ``closed`` and the process exits 0, as closing the window does.
Run under xvfb-run like the rest of the suite (the console needs a display)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_sigterm_closes_the_consoles_session(tmp_path, demo_config):
    if not os.environ.get("DISPLAY"):
        pytest.skip("no display: run the suite under xvfb-run")
    sessions = tmp_path / "sessions"
    cfg = demo_config(tmp_path / "fast.yaml", **{"ct.phantom_voxel_mm": 2.0, "session.folder": str(sessions),
                                                  "session.min_free_gb": 0.0})
    proc = subprocess.Popen([sys.executable, str(ROOT / "main.py"), "--config", str(cfg)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not list(sessions.glob("*/journal.jsonl")) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read()
        (journal,) = sessions.glob("*/journal.jsonl")
        time.sleep(1.0)                                  # the stack runs: previews, tracking
        proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGUSR1)             # main.py: every thread's stack on stderr
            time.sleep(2.0)
            proc.kill()
            pytest.fail("SIGTERM did not end the console in 30 s:\n" + proc.communicate(timeout=10)[1][-20000:])
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        proc.stderr.close()
    assert rc == 0
    records = [json.loads(line) for line in journal.read_text().splitlines() if line.strip()]
    assert records and records[-1]["type"] == "closed"
