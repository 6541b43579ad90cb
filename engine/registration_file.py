"""REG.yaml: a registration ``T_P_Pre`` (CT to patient marker) as the registration commands
write it and ``--config`` reads it.

The file is a config fragment (DESIGN.md: ``registration.state`` and
``registration.T_P_Pre`` are contract keys), so ``python main.py --config REG.yaml`` uses
it: ``registration: {state: known, T_P_Pre: 4x4}``. Other top-level keys are left alone
when reading; comment lines (``#``) written above it say how it was made.
"""

from __future__ import annotations

from pathlib import Path

from engine.configschema import ConfigError, parse_section
from engine.geometry import RigidTransform


def read_registration(path) -> RigidTransform:
    """``T_P_Pre`` of a REG.yaml whose state is known. Raises ``ConfigError`` (file, key,
    reason): unreadable, not YAML, no ``registration`` section, state not known."""
    from engine.config import Registration
    from engine.configschema import read_yaml_file

    p = Path(path)
    _, data = read_yaml_file(p)
    if not isinstance(data, dict) or "registration" not in data:
        raise ConfigError(p, "registration", "missing (expected registration: {state: known, T_P_Pre: 4x4})")
    reg = parse_section(data["registration"], Registration, "registration", p)
    if reg.state != "known":
        raise ConfigError(p, "registration.state", f"must be 'known' to start from, got {reg.state!r}")
    return reg.T_P_Pre


def registration_yaml(T_P_Pre: RigidTransform, comments: list[str] = ()) -> bytes:
    """The text of a REG.yaml (``comments``: one line each, written as ``# ...``)."""
    head = "".join(f"# {c}\n" for c in comments)
    rows = "\n".join("    - [" + ", ".join(repr(float(v)) for v in row) + "]"
                     for row in T_P_Pre.matrix.tolist())
    return (head + "registration:\n  state: known\n  T_P_Pre:\n" + rows + "\n").encode("utf-8")


def write_registration(path, T_P_Pre: RigidTransform, comments: list[str] = ()) -> Path:
    """Write REG.yaml atomically (temp file + rename: never half-written), owner-only."""
    from engine.session_store import atomic_write

    p = Path(path)
    atomic_write(p, registration_yaml(T_P_Pre, comments))
    return p
