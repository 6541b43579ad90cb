"""3D Slicer line markups (``.mrk.json``): read a line's two points, write lines Slicer opens in place.

Conventions (Slicer's ``vtkMRMLMarkupsJsonStorageNode``, markups schema v1.x): the file's
``@schema`` names ``markups-schema-v1.<minor>.<patch>.json``; ``coordinateSystem`` is "LPS"
(also when absent) or "RAS" (x and y negated to get LPS); ``coordinateUnits`` "mm";
a control point's ``positionStatus`` other than "defined" has no position. We write LPS
with the schema URL Slicer itself writes. Any thread may call these; they do file I/O.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

MARKUPS_SCHEMA = ("https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/"
                  "Markups/Resources/Schema/markups-schema-v1.0.3.json#")
_ACCEPTED_SCHEMA = re.compile(r".*markups-schema-v1\.[0-9]+\.[0-9]+\.json#*$")
_LPS_FROM_RAS = np.array([-1.0, -1.0, 1.0])
# Slicer writes this control-point orientation (identity in RAS) into LPS files
_ORIENTATION_LPS = [-1.0, -0.0, -0.0, -0.0, -1.0, -0.0, 0.0, 0.0, 1.0]


class MarkupsError(ValueError):
    """A markups file that is not a usable Slicer line: ``path`` and a one-line ``reason``."""

    def __init__(self, path, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


def line_markup(name: str, p0, p1, labels=("entry", "target"), description: str = "") -> dict:
    """A Slicer Line markup (schema 1.0.3, LPS mm) from ``p0`` to ``p1``."""
    points = []
    for i, (label, p) in enumerate(zip(labels, (p0, p1)), start=1):
        points.append({"id": str(i), "label": label, "description": description,
                       "associatedNodeID": "", "position": [float(v) for v in p],
                       "orientation": list(_ORIENTATION_LPS), "selected": True, "locked": False,
                       "visibility": True, "positionStatus": "defined"})
    length = float(np.linalg.norm(np.subtract(p1, p0)))
    return {"@schema": MARKUPS_SCHEMA,
            "markups": [{"type": "Line", "name": name, "coordinateSystem": "LPS",
                         "coordinateUnits": "mm", "locked": False,
                         "fixedNumberOfControlPoints": False, "labelFormat": "%N-%d",
                         "lastUsedControlPointNumber": 2, "controlPoints": points,
                         "measurements": [{"name": "length", "enabled": True, "value": length,
                                           "units": "mm", "printFormat": "%-#4.4gmm"}]}]}


def write_json(path, obj) -> Path:
    """Write ``obj`` as indented JSON (callers stage it: ``engine.staged_files``)."""
    path = Path(path)
    path.write_text(json.dumps(obj, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def write_json_atomic(path, obj) -> Path:
    """Write ``obj`` as indented JSON via a temporary file and a rename."""
    path = Path(path)
    write_json(path.with_name(path.name + ".tmp"), obj).replace(path)
    return path


def write_line(path, name: str, p0, p1, labels=("entry", "target"), description: str = "") -> Path:
    """Write a line markup file (LPS mm) atomically; returns the path."""
    for p in (p0, p1):
        if np.shape(p) != (3,) or not np.all(np.isfinite(np.asarray(p, float))):
            raise ValueError(f"line markup {name!r}: points must be 3 finite numbers, got {p!r}")
    return write_json_atomic(path, line_markup(name, p0, p1, labels, description))


def _units(m) -> str:
    u = m.get("coordinateUnits", "mm")
    if isinstance(u, dict):                      # a coded entry: UCUM code value
        u = u.get("CodeValue", u.get("codeValue", ""))
    return str(u)


def read_line(path) -> tuple[np.ndarray, np.ndarray, dict]:
    """(first point, second point, facts) of the file's first markup, a Line, in LPS mm.

    ``facts``: ``name``, ``labels`` and ``coordinate_system`` as the file gave them.
    Raises MarkupsError with the reason for anything else.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MarkupsError(path, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MarkupsError(path, f"cannot read ({exc})") from None
    except ValueError as exc:
        raise MarkupsError(path, f"not JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise MarkupsError(path, "not a markups document (top level is not an object)")
    schema = doc.get("@schema")
    if not isinstance(schema, str) or not _ACCEPTED_SCHEMA.match(schema.lower()):
        raise MarkupsError(path, f"@schema must name markups-schema-v1.x.y.json, got {schema!r}")
    marks = doc.get("markups")
    if not isinstance(marks, list) or not marks or not isinstance(marks[0], dict):
        raise MarkupsError(path, "no 'markups' array")
    m = marks[0]
    if m.get("type") != "Line":
        raise MarkupsError(path, f"markups[0] is a {m.get('type')!r}, not a 'Line'")
    cs = m.get("coordinateSystem", "LPS")
    if cs not in ("LPS", "RAS"):
        raise MarkupsError(path, f"coordinateSystem must be 'LPS' or 'RAS', got {cs!r}")
    if _units(m) != "mm":
        raise MarkupsError(path, f"coordinateUnits must be mm, got {_units(m)!r}")
    cps = m.get("controlPoints")
    if not isinstance(cps, list) or len(cps) != 2:
        n = len(cps) if isinstance(cps, list) else 0
        raise MarkupsError(path, f"a line needs 2 control points, this one has {n}")
    pts = []
    for i, cp in enumerate(cps, start=1):
        if not isinstance(cp, dict):
            raise MarkupsError(path, f"control point {i} is not an object")
        status = cp.get("positionStatus", "defined")
        if status != "defined":
            raise MarkupsError(path, f"control point {i} is not placed (positionStatus {status!r})")
        pos = cp.get("position")
        try:
            p = np.array(pos, dtype=np.float64)
        except (TypeError, ValueError):
            p = np.zeros(0)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise MarkupsError(path, f"control point {i}: position must be 3 finite numbers, got {pos!r}")
        pts.append(p * _LPS_FROM_RAS if cs == "RAS" else p)
    facts = {"name": str(m.get("name", "")), "coordinate_system": cs,
             "labels": [str(cp.get("label", "")) for cp in cps]}
    return pts[0], pts[1], facts
