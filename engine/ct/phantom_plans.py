"""Ground-truth S2AI plans of the phantom (entry, target, corridor clearance) and their files.

Computed from the phantom's continuous bone model (not from voxels), so they do not
depend on the voxel size. LPS mm; "left" is patient left (x > 0), "right" its mirror.
"""

from __future__ import annotations

import json
from functools import lru_cache

import numpy as np
from scipy import ndimage as ndi

from engine.ct import phantom_frame as pf
from engine.ct.phantom_build import bone_sdf

TARGET_DEPTH_MM = 100.0          # target lies this far along the corridor from the entry
CLEARANCE_SPAN_MM = (20.0, 90.0)  # s range of the clearance (first 20 mm excluded, paper 3.4)
_GRID_STEP = 0.5                 # mm, local grid for the clearance distance map
_GRID_HALF = 16.0                # mm, half-width of that grid around the axis


def _entry_on_surface(origin, direction) -> np.ndarray:
    """First bone-surface point met coming in along ``direction`` toward ``origin``."""
    s = np.arange(-30.0, 10.0, 0.1)
    pts = origin + s[:, None] * direction
    inside = bone_sdf(pts) < 0
    i = int(np.argmax(inside))
    if not inside[i] or i == 0:
        raise RuntimeError("phantom: the S2AI line does not enter the sacrum where designed")
    lo, hi = s[i - 1], s[i]
    for _ in range(30):                       # bisection on the SDF sign
        mid = 0.5 * (lo + hi)
        if bone_sdf(origin + mid * direction)[0] < 0:
            hi = mid
        else:
            lo = mid
    return origin + hi * direction


def clearance_along(entry, direction) -> float:
    """Min over s in CLEARANCE_SPAN_MM of the axis's distance to the cortex's inner face."""
    helper = np.array([0.0, 0.0, 1.0])
    u = np.cross(direction, helper)
    u /= np.linalg.norm(u)
    v = np.cross(direction, u)
    s = np.arange(0.0, CLEARANCE_SPAN_MM[1] + 20.0, 1.0)
    q = np.arange(-_GRID_HALF, _GRID_HALF + 1e-9, _GRID_STEP)
    S, U, V = np.meshgrid(s, q, q, indexing="ij")
    pts = (entry + S[..., None] * direction + U[..., None] * u + V[..., None] * v).reshape(-1, 3)
    inside = (bone_sdf(pts) < 0).reshape(S.shape)
    edt = ndi.distance_transform_edt(inside, sampling=(1.0, _GRID_STEP, _GRID_STEP))
    # the surface lies half a sample beyond the last bone sample
    edt = np.maximum(edt - _GRID_STEP / 2, 0.0)
    c = len(q) // 2
    ss = np.arange(CLEARANCE_SPAN_MM[0], CLEARANCE_SPAN_MM[1] + 1e-9, 0.25)
    d = ndi.map_coordinates(edt, [ss, np.full_like(ss, c), np.full_like(ss, c)], order=1)
    return float(d.min() - pf.CORTEX_MM)


@lru_cache(maxsize=1)
def _plans_cached() -> str:
    frame = pf.FRAME
    entry = _entry_on_surface(frame.origin, frame.a)
    clearance = np.floor(clearance_along(entry, frame.a) * 10.0) / 10.0
    target = entry + TARGET_DEPTH_MM * frame.a
    left = {"entry": [round(float(v), 3) for v in entry],
            "target": [round(float(v), 3) for v in target],
            "clearance_mm": float(clearance)}
    right = {"entry": [round(float(v), 3) for v in pf.mirror(left["entry"])],
             "target": [round(float(v), 3) for v in pf.mirror(left["target"])],
             "clearance_mm": float(clearance)}
    return json.dumps({"left": left, "right": right})


def ground_truth_plans() -> dict:
    """``{"left": {"entry", "target", "clearance_mm"}, "right": {...}}`` (CT.plans.json)."""
    return json.loads(_plans_cached())


def trajectory_angles(entry, target) -> tuple[float, float]:
    """(lateral, caudal) degrees of entry -> target: lateral in the axial plane from the
    sagittal plane, caudal below the axial plane (LPS; the phantom's pelvis is upright)."""
    d = np.asarray(target, float) - np.asarray(entry, float)
    d /= np.linalg.norm(d)
    lateral = np.degrees(np.arctan2(abs(d[0]), abs(d[1])))
    caudal = np.degrees(np.arcsin(-d[2]))
    return float(lateral), float(caudal)
