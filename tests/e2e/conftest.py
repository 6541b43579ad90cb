"""Shared by the e2e tests: the demo config with some settings changed, checked to have taken
(``demo_config``), and running ``main.py`` as a user does (``main_cli``)."""

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]


def write_demo_config(path: Path, **settings) -> Path:
    """Write config/default.yaml to ``path`` with dotted settings changed
    (``write_demo_config(p, **{"ct.phantom_voxel_mm": 2.0})``). Each key must already be in
    the demo file (a renamed key fails here, not silently), and the loaded config must show
    each new value."""
    from engine.config import load_config

    data = yaml.safe_load((ROOT / "config" / "default.yaml").read_text(encoding="utf-8"))
    for dotted, value in settings.items():
        *sections, key = dotted.split(".")
        node = data
        for s in sections:
            node = node[s]
        assert key in node, f"{dotted} is not in config/default.yaml"
        node[key] = value
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    cfg = load_config(path)
    for dotted, value in settings.items():
        got = cfg
        for part in dotted.split("."):
            got = getattr(got, part)
        assert got == value, f"{dotted}: wrote {value!r}, the config has {got!r}"
    return path


@pytest.fixture(scope="session")
def demo_config():
    return write_demo_config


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
