"""The calibration files a config loads: SOURCE.yaml, TOOL.yaml and REG.yaml.

Each is one config section (the values it measured) plus a ``record`` of how it was made::

    carm: {T_C_Source: 4x4, K_detector: 3x3 (only when K was refined), record: {...}}
    tool: {tip_mm: [x, y, z], n_tool: [x, y, z] (once spin-calibrated), record: {...}}
    registration: {state: known, T_P_Pre: 4x4, record: {...}}

A config names them with ``carm.calibration_file``, ``tool.calibration_file`` and
``registration.file`` (relative to the config file's folder); their values replace the inline
ones (:func:`apply_calibration_files`, called by ``engine.config.load_config``). ``record``
holds at least ``date_utc`` (ISO 8601) and ``method``; the rest (RMS, shots or poses used,
C-arm model, input hashes, software version) is free-form and carried into
``Config.calibrations`` for the session's provenance and age / C-arm-model warnings.
Bad files raise ``ConfigError(file, key, reason)``. Writing is atomic (temp file + rename).
Any thread.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import yaml

from engine.configschema import ConfigError, Mat4, Vec3, parse_section, read_yaml_file
from engine.geometry import GeometryError, RigidTransform, validate_intrinsics

HEADER = "# {what}, written by `python main.py {command}`. Research use only - not for clinical use.\n" \
         "# Use it from a config file: {key}: {name}\n"


@dataclass(frozen=True)
class CArmFile:
    T_C_Source: Mat4
    K_detector: Optional[list[list[float]]] = None

    def validate(self) -> str | None:
        return check_K_detector(self.K_detector)


@dataclass(frozen=True)
class ToolFile:
    tip_mm: Vec3
    n_tool: Optional[Vec3] = None

    def validate(self) -> str | None:
        if self.n_tool is not None and abs(float(np.linalg.norm(self.n_tool)) - 1.0) > 1e-3:
            return f"n_tool: must be a unit vector (|n| = {float(np.linalg.norm(self.n_tool)):.4f})"
        return None


@dataclass(frozen=True)
class RegistrationFile:
    T_P_Pre: Mat4
    state: Literal["known"] = "known"


SECTIONS = {"carm": CArmFile, "tool": ToolFile, "registration": RegistrationFile}


@dataclass(frozen=True)
class CalibrationRef:
    """A calibration file a config loaded: its section, path, SHA-256 and record."""

    section: str
    path: str
    sha256: str
    record: dict = field(default_factory=dict)


def check_K_detector(K) -> str | None:
    if K is None:
        return None
    try:
        validate_intrinsics(K, "K_detector")
    except GeometryError as exc:
        return f"K_detector: {str(exc).removeprefix('K_detector: ')}"
    return None


def read_calibration_file(path, section: str):
    """``(values dataclass, record dict, sha256)`` of a calibration file for ``section``."""
    p = Path(path)
    raw, data = read_yaml_file(p)
    if not isinstance(data, dict) or set(data) != {section}:
        found = ", ".join(map(str, data)) if isinstance(data, dict) else type(data).__name__
        raise ConfigError(p, "", f"must hold exactly one section {section!r}, found: {found or 'nothing'}")
    body = data[section]
    if not isinstance(body, dict):
        raise ConfigError(p, section, f"must be a mapping, got {type(body).__name__}")
    body = dict(body)
    record = body.pop("record", None)
    if not isinstance(record, dict) or not isinstance(record.get("date_utc"), str) \
            or not isinstance(record.get("method"), str):
        raise ConfigError(p, f"{section}.record", "must be a mapping with date_utc and method (strings)")
    values = parse_section(body, SECTIONS[section], section, p)
    return values, record, hashlib.sha256(raw).hexdigest()


def base_record(method: str, **facts) -> dict:
    """A file's ``record``: UTC date, method, software version, then ``facts``."""
    from engine.session_provenance import software_version, utc_now

    return {"date_utc": utc_now(), "method": method, "software_version": software_version(), **facts}


def plain(v):
    """YAML-safe plain types (numpy and transforms made lists and floats)."""
    if isinstance(v, RigidTransform):
        return [[float(x) for x in row] for row in v.matrix]
    if isinstance(v, np.ndarray):
        return plain(v.tolist())
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if isinstance(v, dict):
        return {str(k): plain(x) for k, x in v.items()}
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    return v


def write_calibration_file(path, section: str, values: dict, record: dict, *, what: str,
                           command: str) -> Path:
    """Write ``{section: {**values, record}}`` atomically, after checking it reads back."""
    p = Path(path)
    body = {**plain(values), "record": plain(record)}
    parse_section(dict(plain(values)), SECTIONS[section], section, p)        # never write a bad file
    key = {"carm": "carm.calibration_file", "tool": "tool.calibration_file",
           "registration": "registration.file"}[section]
    text = HEADER.format(what=what, command=command, key=key, name=p.name)
    text += yaml.safe_dump({section: body}, sort_keys=False, default_flow_style=None, width=100)
    tmp = p.with_name(f".{p.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)
    return p


_KEYS = (("carm", "calibration_file"), ("tool", "calibration_file"), ("registration", "file"))


def apply_calibration_files(cfg):
    """``cfg`` with the values of the calibration files it names (relative to its folder),
    and ``cfg.calibrations`` listing them. Raises ConfigError (file, key, reason)."""
    refs, changes = [], {}
    for section, key in _KEYS:
        sec = getattr(cfg, section)
        name = getattr(sec, key)
        if not name:
            continue
        path = cfg.resolve(name)
        if not path.is_file():
            raise ConfigError(cfg.source_path or "<config>", f"{section}.{key}", f"file not found: {path}")
        values, record, sha = read_calibration_file(path, section)
        refs.append(CalibrationRef(section, str(path), sha, record))
        fields = {f.name: getattr(values, f.name) for f in dataclasses.fields(values)}
        if section == "tool" and fields["n_tool"] is None:
            del fields["n_tool"]                       # not spin-calibrated: keep the configured axis
        if section == "carm" and fields["K_detector"] is None:
            del fields["K_detector"]
        changes[section] = dataclasses.replace(sec, **fields)
    if not refs:
        return cfg
    return dataclasses.replace(cfg, **changes, calibrations=tuple(refs))
