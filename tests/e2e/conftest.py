"""Helpers for running ``main.py`` as a user does (fixture ``main_cli``)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


class MainCli:
    """``run(*args, config=...)`` runs main.py; ``one_error_line(result)`` checks the exit-2 rule."""

    root = ROOT

    @staticmethod
    def run(*args, config=None, timeout=180, cwd=None):
        cmd = [sys.executable, str(ROOT / "main.py")] + (["--config", str(config)] if config else [])
        return subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True,
                              timeout=timeout, cwd=cwd)

    @staticmethod
    def one_error_line(r) -> str:
        """The single ``error: ...`` line of a run that must exit 2 without a traceback."""
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2, (r.returncode, r.stderr)
        assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
        assert "Traceback" not in r.stderr
        return lines[0]


@pytest.fixture(scope="session")
def main_cli():
    return MainCli()
