"""A small typed-YAML validator: dataclass fields with ranges become checked settings.

Each field's type hint drives the check: ``float``, ``int``, ``bool``, ``str``,
``Literal[...]``, ``Optional[...]``, nested dataclasses, ``Vec3`` (3 floats), ``Mat4``
(4x4 rigid transform, returned as a ``RigidTransform``) and ``list[...]``. Ranges ride on
``Annotated[float, Range(lo, hi)]``. Errors name the file, the dotted key and what is wrong.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Union, get_args, get_origin, get_type_hints

import numpy as np

from engine.geometry import GeometryError, RigidTransform


class ConfigError(ValueError):
    """A bad setting: ``file``, dotted ``key`` and a one-line ``message``."""

    def __init__(self, file, key: str, message: str):
        self.file = str(file)
        self.key = key
        self.message = message
        where = f"{self.file}: {key}: " if key else f"{self.file}: "
        super().__init__(where + message)


@dataclass(frozen=True)
class Range:
    """Inclusive numeric bounds; ``lo_open``/``hi_open`` make a bound strict."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def check(self, v: float) -> str | None:
        if self.lo is not None and (v < self.lo or (self.lo_open and v == self.lo)):
            return f"must be {'>' if self.lo_open else '>='} {self.lo}, got {v}"
        if self.hi is not None and (v > self.hi or (self.hi_open and v == self.hi)):
            return f"must be {'<' if self.hi_open else '<='} {self.hi}, got {v}"
        return None


class Vec3(tuple):
    """Marker type: three finite floats."""


class Mat4:
    """Marker type: a 4x4 rigid transform (nested lists), parsed to RigidTransform."""


def _type_name(tp) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    return getattr(tp, "__name__", str(tp))


def _check(value: Any, tp, key: str, file) -> Any:
    def bad(msg):
        raise ConfigError(file, key, msg)

    rng = None
    if get_origin(tp) is Annotated:
        tp, *extra = get_args(tp)
        rng = next((e for e in extra if isinstance(e, Range)), None)
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            if type(None) in get_args(tp):
                return None
            bad("must not be empty")
        return _check(value, args[0] if len(args) == 1 else tp, key, file)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            close = difflib.get_close_matches(str(value), [str(c) for c in choices], n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            bad(f"must be one of {', '.join(repr(c) for c in choices)}, got {value!r}{hint}")
        return value
    if origin is list:
        (item,) = get_args(tp)
        if not isinstance(value, list):
            bad(f"must be a list, got {type(value).__name__}")
        return [_check(v, item, f"{key}[{i}]", file) for i, v in enumerate(value)]
    if dataclasses.is_dataclass(tp):
        return parse_section(value, tp, key, file)
    if tp is Vec3:
        if not (isinstance(value, list) and len(value) == 3
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            bad(f"must be a list of 3 numbers, got {value!r}")
        if not all(np.isfinite(value)):
            bad("must be finite")
        return tuple(float(v) for v in value)
    if tp is Mat4:
        try:
            return RigidTransform.from_matrix(value, what="matrix", tol=1e-4)
        except GeometryError as exc:
            bad(str(exc).replace("matrix: ", ""))
    if tp is bool:
        if not isinstance(value, bool):
            bad(f"must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            bad(f"must be an integer, got {value!r}")
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            bad(f"must be a number, got {value!r}")
        value = float(value)
        if not np.isfinite(value):
            bad("must be finite")
    elif tp is str:
        if not isinstance(value, str):
            bad(f"must be a string, got {value!r}")
    if rng is not None and (msg := rng.check(value)) is not None:
        bad(msg)
    return value


def parse_section(data: Any, cls, prefix: str, file):
    """Build dataclass ``cls`` from a YAML mapping; missing keys with defaults are filled."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(file, prefix, f"must be a mapping, got {type(data).__name__}")
    hints = get_type_hints(cls, include_extras=True)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k in data:
        if k not in fields:
            key = f"{prefix}.{k}" if prefix else str(k)
            close = difflib.get_close_matches(str(k), list(fields), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(file, key, f"unknown key{hint}")
    kwargs = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name in data:
            kwargs[name] = _check(data[name], hints[name], key, file)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(file, key, "missing required key")
    try:
        obj = cls(**kwargs)
    except (ValueError, GeometryError) as exc:
        raise ConfigError(file, prefix, str(exc)) from None
    check = getattr(obj, "validate", None)
    if check is not None:
        msg = check()
        if msg:
            sub, _, text = msg.partition(": ")
            raise ConfigError(file, f"{prefix}.{sub}" if prefix else sub, text)
    return obj



def _unique_key_loader():
    import yaml

    class UniqueKeyLoader(yaml.SafeLoader):
        """PyYAML's safe loader, but a key given twice in one mapping is an error: plain YAML
        keeps the last silently, so a pasted second ``carm:`` block would win unseen."""

        def construct_mapping(self, node, deep=False):
            seen = set()
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=deep)
                try:
                    duplicate = key in seen
                except TypeError:            # unhashable: the base class reports it
                    continue
                if duplicate:
                    raise yaml.constructor.ConstructorError(
                        "while constructing a mapping", node.start_mark,
                        f"duplicate key {key!r}", key_node.start_mark)
                seen.add(key)
            return super().construct_mapping(node, deep)

    return UniqueKeyLoader


def read_yaml_file(path) -> tuple[bytes, object]:
    """(raw bytes, parsed document) of a YAML file (safe loader; a key given twice is an
    error); ConfigError(file, "", reason) for an unreadable file, non-UTF-8 text or a
    syntax error (with its line)."""
    import yaml
    from pathlib import Path

    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(p, "", f"cannot read ({exc.strerror or exc})") from None
    try:
        return raw, yaml.load(raw.decode("utf-8"), Loader=_unique_key_loader())
    except UnicodeDecodeError:
        raise ConfigError(p, "", "not UTF-8 text") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise ConfigError(p, "", f"{where}{problem}") from None
