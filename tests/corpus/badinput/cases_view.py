"""Broken VIEW.json files for ``drr --view`` (engine/drr/view.py): non-rigid poses, NaN,
zero focal length, wrong shapes and types, unreadable files. The CT is the good one."""

from __future__ import annotations

import json

from . import case
from .fixtures import CT, view_dict

NAN, INF = float("nan"), float("inf")


def drr_view(name: str = "view.json") -> list[str]:
    return ["drr", "--ct", CT, "--view", name, "--out", "out.png", "--raw", "out.npy"]


def _pose(**entries):
    """The good pose with matrix entries replaced, e.g. ``_pose(m00=2.0)``."""
    T = view_dict()["T_pre_source"]
    for key, value in entries.items():
        T[int(key[1])][int(key[2])] = value
    return T


def _register(name: str, what: str, expect, change):
    def make(d):
        v = view_dict()
        change(v)
        (d / "view.json").write_text(json.dumps(v))       # allow_nan: writes NaN / Infinity tokens
        return drr_view()
    make.__name__ = name.replace("-", "_")
    case("view", what, expect, name=name)(make)


def _set(**kw):
    return lambda v: v.update(kw)


def _drop(*keys):
    return lambda v: [v.pop(k) for k in keys]


def _k(row, col, value):
    def change(v):
        v["K"][row][col] = value
    return change


for _name, _what, _expect, _change in [
    ("view-scaled-rotation", "rotation scaled by 2 (not rigid)", ("rigid",), _set(T_pre_source=_pose(m00=2.0))),
    ("view-reflection", "a mirror (det -1)", ("rigid",),
     lambda v: v.update(T_pre_source=[[-x for x in row[:3]] + row[3:] if i < 3 else row
                                      for i, row in enumerate(v["T_pre_source"])])),
    ("view-shear", "a sheared rotation block", ("rigid",), _set(T_pre_source=_pose(m01=0.3))),
    ("view-bottom-row", "bottom row not 0 0 0 1", ("rigid",), _set(T_pre_source=_pose(m30=0.5))),
    ("view-pose-nan", "NaN in the pose's translation", ("nan",), _set(T_pre_source=_pose(m03=NAN))),
    ("view-pose-inf", "infinity in the pose", ("nan", "infinity"), _set(T_pre_source=_pose(m13=INF))),
    ("view-pose-3x4", "a 3x4 pose", ("shape",), lambda v: v.update(T_pre_source=v["T_pre_source"][:3])),
    ("view-pose-ragged", "a pose with a short row", ("not numeric", "shape"),
     lambda v: v["T_pre_source"][1].pop()),
    ("view-pose-strings", "pose entries as words", ("not numeric",),
     _set(T_pre_source=[["a"] * 4] * 4)),
    ("view-pose-null", "pose is null", ("not numeric", "shape"), _set(T_pre_source=None)),
    ("view-zero-focal", "zero focal length", ("focal",), _set(K=[[0, 0, 11.5], [0, 0, 11.5], [0, 0, 1]])),
    ("view-negative-focal", "negative focal length", ("focal",), _k(1, 1, -96.0)),
    ("view-k-nan", "NaN principal point", ("nan",), _k(0, 2, NAN)),
    ("view-k-inf", "infinite focal length", ("nan", "infinity"), _k(0, 0, INF)),
    ("view-k-2x2", "a 2x2 K", ("shape",), _set(K=[[96, 0], [0, 96]])),
    ("view-k-last-row", "K's last row not 0 0 1", ("last row",), _k(2, 2, 2.0)),
    ("view-k-lower", "K with a lower-triangle entry", ("triangular",), _k(1, 0, 3.0)),
    ("view-width-zero", "width 0", ("width",), _set(width=0)),
    ("view-width-negative", "negative height", ("height",), _set(height=-24)),
    ("view-width-fraction", "width 24.5", ("width",), _set(width=24.5)),
    ("view-width-huge", "width 100000 pixels", ("width",), _set(width=100000)),
    ("view-width-string", "width as a string", ("width",), _set(width="24")),
    ("view-width-bool", "width true", ("width",), _set(width=True)),
    ("view-width-inf", "width Infinity", ("width",), _set(width=INF)),
    ("view-missing-keys", "no K and no height", ("missing",), _drop("K", "height")),
]:
    _register(_name, _what, _expect, _change)


@case("view", "the JSON is a list, not an object", ("object",))
def view_is_list(d):
    (d / "view.json").write_text("[1, 2, 3]")
    return drr_view()


@case("view", "invalid JSON", ("json",))
def view_invalid_json(d):
    (d / "view.json").write_text('{"K": [[96, 0, 11.5], ')
    return drr_view()


@case("view", "an empty file", ("json",))
def view_empty(d):
    (d / "view.json").write_text("")
    return drr_view()


@case("view", "binary, not UTF-8", ("cannot read", "utf-8", "decode"))
def view_binary(d):
    (d / "view.json").write_bytes(b"\xff\xfe\x00\x9c" * 50)
    return drr_view()


@case("view", "the view file does not exist", ("not found",))
def view_missing(d):
    return drr_view("absent.json")


@case("view", "the view path is a folder", ("not a file",))
def view_is_folder(d):
    (d / "view.json").mkdir()
    return drr_view()
