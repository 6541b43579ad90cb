"""Is the cannula on the plan? Judged as the surgeon does: on the accepted shots, the live
trajectory overlay (``engine.augmentation.trajectory_overlay``, paper eqs. 5–7) against the
planned trajectory projected on the same shot.

Per shot, two misses, each measured in the image and scaled to millimetres at the anatomy
(pixels × depth / focal length, at the planned point's depth along the shot's ray):
``tip_mm`` — the overlay's tip vs the planned entry; ``axis_mm`` — the overlay's point
``ALIGN_DEPTH_MM`` ahead of the tip vs the plan's point that far along it (an axis error
of 1° shows as ≈ 1 mm there). A view sees only the miss across its own ray; the three
views (AP, inlet, teardrop — the last one looking down the corridor, where the whole axis
error shows) together see all of it. Aligned: every shot within ``ALIGN_MAX_TIP_MM`` and
``ALIGN_MAX_AXIS_MM``.

After drilling, :func:`drilled_miss` checks the verification shot the same way with the
tool advanced: its tip against the plan's point at the drilled depth, and the point the
drilled length behind the tip against the entry.

Poses are ``T_a_b`` 4x4 / RigidTransform (mm): the shot's frozen ``T_P_source`` and
``T_pre_source``, the live tracked ``T_S_T`` and ``T_S_P``; the plan in CT (LPS) mm.
Pure numpy; any thread.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from engine.augmentation import distance_to_polyline, trajectory_overlay
from engine.autopilot.criteria import json_number
from engine.geometry import RigidTransform, project
from engine.kinematics import T_T_source_on_shot, Tool, project_cannula

ALIGN_MAX_TIP_MM = 2.0       # overlay tip vs planned entry, every accepted shot
ALIGN_MAX_AXIS_MM = 2.5      # overlay vs plan ALIGN_DEPTH_MM ahead (≈ 2.4° of axis)
ALIGN_DEPTH_MM = 60.0        # the shortest S2AI screw (DESIGN.md: 60–90 mm)
VERIFY_MAX_MM = 3.0          # drilled track vs plan on the verification shot


def _T(m) -> RigidTransform:
    return m if isinstance(m, RigidTransform) else RigidTransform(np.asarray(m, dtype=np.float64))


@dataclass(frozen=True)
class ShotMiss:
    """The cannula's miss on one shot: ``tip_mm`` and ``axis_mm`` (see the module doc)."""

    shot_id: str
    view: str
    tip_mm: float
    axis_mm: float

    def to_dict(self) -> dict:
        return {"shot": self.shot_id, "view": self.view, "tip_mm": json_number(self.tip_mm, 3),
                "axis_mm": json_number(self.axis_mm, 3)}


@dataclass(frozen=True)
class Alignment:
    """Misses on every accepted shot, and the verdict against ``tip_max`` / ``axis_max``."""

    misses: tuple
    tip_max: float = ALIGN_MAX_TIP_MM
    axis_max: float = ALIGN_MAX_AXIS_MM

    @property
    def score(self) -> float:
        """max over shots of (miss / limit): ≤ 1 is aligned."""
        return max(max(m.tip_mm / self.tip_max, m.axis_mm / self.axis_max) for m in self.misses)

    @property
    def ok(self) -> bool:
        return bool(self.misses) and self.score <= 1.0

    def text(self) -> str:
        return ", ".join(f"{m.view} tip {m.tip_mm:.1f} axis {m.axis_mm:.1f} mm" for m in self.misses)

    def to_dict(self) -> dict:
        return {"ok": self.ok, "score": json_number(self.score), "shots": [m.to_dict() for m in self.misses],
                "limits": {"tip_mm": self.tip_max, "axis_mm": self.axis_max}}


def _plan_points(plan: Mapping, depths) -> np.ndarray:
    entry, target = np.asarray(plan["entry"], float), np.asarray(plan["target"], float)
    d = (target - entry) / np.linalg.norm(target - entry)
    return entry[None, :] + np.asarray(depths, float)[:, None] * d[None, :]


def _miss_mm(K, T_pre_source: RigidTransform, plan_pts: np.ndarray, uv_tool: np.ndarray) -> np.ndarray:
    """Image distance of tool points from plan points, in mm at each plan point's depth."""
    uv_plan, ok = project(K, T_pre_source, plan_pts)
    z = (T_pre_source.inverse() @ plan_pts)[:, 2]
    px = np.linalg.norm(np.asarray(uv_tool) - uv_plan, axis=1)
    out = px * z / float(np.asarray(K)[0, 0])
    return np.where(ok & np.all(np.isfinite(uv_tool), axis=1), out, np.inf)


def shot_miss(shot, T_S_T, T_S_P, tool: Tool, plan: Mapping, depth_mm: float = ALIGN_DEPTH_MM) -> ShotMiss:
    """The live cannula's miss of ``plan`` on one shot (a ShotEvent-like object with
    ``shot_id``, ``view``, ``K``, ``image``, ``T_P_source``, ``T_pre_source``)."""
    ov = trajectory_overlay(shot.K, shot.image.shape[:2], _T(shot.T_P_source), _T(T_S_T), _T(T_S_P),
                            tool, length_mm=depth_mm, samples=2)
    uv_tool = np.stack([ov.tip, ov.axis[-1]])
    tip, axis = _miss_mm(shot.K, _T(shot.T_pre_source), _plan_points(plan, [0.0, depth_mm]), uv_tool)
    return ShotMiss(shot.shot_id, shot.view, float(tip), float(axis))


def alignment(shots: Sequence, T_S_T, T_S_P, tool: Tool, plan: Mapping) -> Alignment:
    """The verdict over the accepted shots (each must be anchored: ``T_P_source`` set)."""
    return Alignment(tuple(shot_miss(s, T_S_T, T_S_P, tool, plan) for s in shots))


STEEL_RIDGE = 1.0          # −ln(I/I0) above the local anatomy: only metal attenuates this much


def wire_offset_px(image_raw, axis_uv, band_px: float = 12.0) -> tuple[float | None, int]:
    """Where the K-wire's shadow lies against the drawn trajectory on a shot: the distance
    (px) from the attenuation-weighted centre of the steel within ``band_px`` of the drawn
    polyline ``axis_uv`` (detector-frame pixels; a point when seen end-on) to that
    polyline, and how many steel pixels were seen (None, 0 when no wire is in view).
    ``image_raw``: the shot, larger = more attenuation."""
    from scipy.ndimage import median_filter

    raw = np.asarray(image_raw, np.float64)
    ridge = raw - median_filter(raw, size=21)
    vs, us = np.nonzero(ridge > STEEL_RIDGE)
    if len(us) == 0:
        return None, 0
    pts = np.column_stack([us, vs]).astype(float)
    near = distance_to_polyline(pts, axis_uv) < band_px
    if near.sum() < 5:
        return None, int(near.sum())
    w = ridge[vs[near], us[near]]
    centre = (pts[near] * w[:, None]).sum(0) / w.sum()
    return float(distance_to_polyline(centre[None], axis_uv)[0]), int(near.sum())


def drilled_miss(shot, T_S_T, T_S_P, tool: Tool, plan: Mapping, drilled_mm: float) -> ShotMiss:
    """After drilling ``drilled_mm`` along the tool axis: the tip vs the plan's point at that
    depth (``tip_mm``) and the tool's point ``drilled_mm`` behind the tip vs the entry
    (``axis_mm``), on the verification shot."""
    T_T_src = T_T_source_on_shot(_T(T_S_T), _T(T_S_P), _T(shot.T_P_source))
    uv, _ = project_cannula(shot.K, T_T_src, tool, [0.0, -drilled_mm])
    tip, back = _miss_mm(shot.K, _T(shot.T_pre_source), _plan_points(plan, [drilled_mm, 0.0]), uv)
    return ShotMiss(shot.shot_id, shot.view, float(tip), float(back))
