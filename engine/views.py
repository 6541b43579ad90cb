"""The standard S2AI views as principal-ray directions in the CT frame — the one helper.

DESIGN.md "Clinical and device figures": **AP** along the pelvis's antero-posterior axis;
**inlet** tilted caudally until the anterior S1 and S2 bodies overlap (≈ 25°, clinical
range 12–38°); **teardrop** (obturator-outlet) looking down the supra-acetabular corridor
that the S2AI screw follows: along the plan, from its target (near the AIIS) toward its
entry (posterior, medial). Directions are unit vectors from the source toward the
detector; the source is anterior (a prone patient, the tube under the table), so every
beam runs anterior → posterior. The pelvis axes default to the CT's LPS axes; pass the
pelvis's own (in CT coordinates) when the patient was scanned rotated. Pure; any thread.
"""

from __future__ import annotations

import numpy as np

from engine.geometry import GeometryError

VIEWS = ("ap", "inlet", "teardrop")
DEFAULT_INLET_TILT_DEG = 25.0


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n == 0:
        raise GeometryError("a direction must be a finite non-zero vector")
    return v / n


def view_direction(view: str, plan=None, inlet_tilt_deg: float = DEFAULT_INLET_TILT_DEG,
                   posterior_pre=(0.0, 1.0, 0.0), superior_pre=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Principal ray (source → detector, CT LPS unit vector) of ``view``.

    ``plan``: {"entry", "target"} (CT mm) — needed for the teardrop, whose ray runs from
    the target toward the entry so the screw is seen end-on."""
    p = unit(posterior_pre)
    s = unit(np.asarray(superior_pre, float) - (np.dot(superior_pre, p)) * p)
    if view == "ap":
        return p
    if view == "inlet":
        t = np.radians(inlet_tilt_deg)
        return unit(np.cos(t) * p - np.sin(t) * s)
    if view == "teardrop":
        if plan is None:
            raise ValueError("the teardrop view needs the side's plan (entry and target)")
        return unit(np.subtract(plan["entry"], plan["target"]))
    raise ValueError(f"view must be one of {', '.join(VIEWS)}, not {view!r}")
