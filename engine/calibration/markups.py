"""3D Slicer markups point lists (``.mrk.json``) as named LPS points, for paired-point
registration. Accepts markups of type "Fiducial" (Slicer 4.11+ "point list"), each control
point's ``position`` in the file's ``coordinateSystem`` ("LPS", or "RAS": x and y negated);
points whose ``positionStatus`` is not "defined" are skipped. Any thread (file I/O).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from engine.calibration import CalibrationError, read_json


def read_fiducials(path) -> tuple[list[str], np.ndarray]:
    """(labels, points (N, 3) LPS mm) of every Fiducial markup in the file."""
    p = Path(path)
    data = read_json(p)
    markups = data.get("markups")
    if not isinstance(markups, list):
        raise CalibrationError(p, 'not a Slicer markups file (no "markups" list)')
    labels, pts = [], []
    for m in markups:
        if not isinstance(m, dict) or m.get("type") != "Fiducial":
            continue
        system = str(m.get("coordinateSystem", "LPS")).upper()
        if system not in ("LPS", "RAS"):
            raise CalibrationError(p, f"coordinateSystem {system!r}: expected LPS or RAS")
        flip = np.array([-1.0, -1.0, 1.0]) if system == "RAS" else np.ones(3)
        for k, cp in enumerate(m.get("controlPoints") or []):
            if cp.get("positionStatus", "defined") != "defined":
                continue
            pos = cp.get("position")
            if not (isinstance(pos, list) and len(pos) == 3 and all(isinstance(v, (int, float)) for v in pos)):
                raise CalibrationError(p, f"control point {k}: position must be three numbers")
            labels.append(str(cp.get("label") or f"F-{k + 1}"))
            pts.append(np.asarray(pos, dtype=np.float64) * flip)
    if not pts:
        raise CalibrationError(p, "no defined points in a Fiducial markup")
    return labels, np.array(pts)
