"""Shared by the e2e tests: the demo config with some settings changed, checked to have taken."""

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
