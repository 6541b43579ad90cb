"""Guidance to the standard views: target C-arm poses and the move left, in the C-arm's own terms.

**Targets** (:class:`ViewTarget`): a standard view — AP, inlet (tilted caudally by
``guidance.inlet_tilt_deg``), teardrop (the principal ray along the side's plan) — as a
principal ray (``engine.views.view_direction`` with the pelvis's axes, CT LPS) through a
centre point (:func:`view_centres`); or a stored view — the patient-anchored source pose
``T_P_source`` of an accepted shot ("Return to AP").

**Joints.** The C-arm's kinematic model (``CArmKinematics``: orbital, angular, lift,
wig-wag, in/out) is defined in its base frame; ``T_S_Base`` places that frame in the
tracker's. The C-arm's joints now come from the *tracked* gantry marker by the model's
closed-form inverse: ``joints(inv(T_S_Base) · T_S_C · T_C_Source)``; a standard target's
joints from the model's ``solve`` (the ray moved into the base frame through the tracked
patient: ``T_S_P · T_P_Pre``); a stored target's from the inverse of
``inv(T_S_Base) · T_S_P · T_P_source``. The move left is target minus now, per joint.
Both ends go through the same tracked chain (and its calibration), so at the target pose
every delta is zero (to rounding) and the live DRR shows the target view.

**Assumption, said plainly:** the C-arm base does not move during the procedure and
``T_S_Base`` is known. In the simulated OR the room is the tracker frame (identity). For a
real C-arm it is measured once (:func:`base_from_reference`): the tracked source pose at
any position whose joint readings are known from the C-arm's own display. The model's link
lengths (reach, source to isocentre) are the class-typical ones, so in/out and wig-wag
deltas carry their error (the swivel's radius) while orbital and angular deltas, rotations
about the C's own axes, do not. A base that moved (the C-arm rolled) makes the deltas
wrong; ``model_residual_deg`` (how far the tracked pose's roll about the beam is from any
pose the model can make) grows then, and is published with every reading.

Units: degrees (orbital, angular), mm (lift, in/out, and the wig-wag as the isocentre's
travel: swivel radius × angle); frames ``T_a_b``. Pure numpy; any thread.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Mapping, Optional

import numpy as np

from engine.geometry import RigidTransform
from engine.procedure_events import GuidanceEvent, JointDelta
from engine.tracking.carm_kinematics import JOINTS, CArmJoints, CArmKinematics, CArmLimitError
from engine.views import view_direction

ANGLE_JOINTS = ("orbital", "angular")
# what a positive delta asks for (the model's conventions, engine/tracking/carm_kinematics.py)
HINTS = {"orbital": ("toward the far side", "toward the base"), "angular": ("cranial", "caudal"),
         "lift": ("up", "down"), "inout": ("in, toward the patient", "out"),
         "wigwag": ("counter-clockwise seen from above", "clockwise seen from above")}
LABELS = {"orbital": "Orbital", "angular": "Angular", "lift": "Lift", "inout": "In/out", "wigwag": "Wig-wag"}


@dataclass(frozen=True, eq=False)
class ViewTarget:
    """What guidance aims at. ``mode`` "standard": the ray ``direction_pre`` (unit, source to
    detector) through ``centre_pre`` (CT LPS mm); "return": the stored pose ``T_P_source``
    of shot ``shot_id``."""

    view: str
    mode: str
    direction_pre: Optional[np.ndarray] = None
    centre_pre: Optional[np.ndarray] = None
    T_P_source: Optional[RigidTransform] = None
    shot_id: Optional[str] = None


def view_centres(plans: Optional[Mapping], fallback_pre, phantom: bool = False) -> dict[str, np.ndarray]:
    """The point each bilateral view is centred on (CT LPS mm): for the built-in phantom its
    designed landmarks (``engine.ct.phantom.view_target``: the pelvis centre for AP, the S1
    body for the inlet); otherwise the centre of the plans' entries and targets (the S2AI
    corridors), or ``fallback_pre`` (e.g. the CT's centre) without plans."""
    if phantom:
        from engine.ct.phantom import view_target

        return {"ap": view_target("ap"), "inlet": view_target("inlet")}
    pts = [np.asarray(p[k], float) for p in (plans or {}).values() for k in ("entry", "target")]
    c = np.mean(pts, axis=0) if pts else np.asarray(fallback_pre, float)
    return {"ap": c.copy(), "inlet": c.copy()}


def standard_target(view: str, plan: Optional[Mapping], centres: Mapping, gcfg) -> ViewTarget:
    """The standard ``view`` for a side: ``plan`` {"entry", "target"} (needed for the
    teardrop, centred on the plan's midpoint), ``centres`` from :func:`view_centres`,
    ``gcfg`` the ``GuidanceConfig`` (inlet tilt, pelvis axes). ValueError without a plan
    for the teardrop."""
    d = view_direction(view, plan, inlet_tilt_deg=gcfg.inlet_tilt_deg, posterior_pre=gcfg.posterior_pre,
                       superior_pre=gcfg.superior_pre)
    if view == "teardrop":
        centre = (np.asarray(plan["entry"], float) + np.asarray(plan["target"], float)) / 2
    else:
        centre = np.asarray(centres[view], float)
    return ViewTarget(view, "standard", d, centre)


def stored_target(view: str, shot_id: str, T_P_source) -> ViewTarget:
    """Return to an accepted shot's pose (``T_P_source``, 4x4 or RigidTransform)."""
    T = T_P_source if isinstance(T_P_source, RigidTransform) else RigidTransform(np.asarray(T_P_source, float))
    return ViewTarget(view, "return", T_P_source=T, shot_id=shot_id)


def base_from_reference(kin: CArmKinematics, T_S_Source_ref: RigidTransform, joints_ref: CArmJoints) -> RigidTransform:
    """``T_S_Base`` from one tracked source pose (``T_S_C · T_C_Source``) at known joints."""
    return T_S_Source_ref @ kin.source_pose(joints_ref).inverse()


def joint_difference(a: CArmJoints, b: CArmJoints) -> CArmJoints:
    """``a - b`` per joint, angles wrapped to (-180, 180]."""
    out = {}
    for k in JOINTS:
        d = getattr(a, k) - getattr(b, k)
        if k in ANGLE_JOINTS:
            d = -((-d + 180.0) % 360.0 - 180.0)
        out[k] = float(d)
    return CArmJoints(**out)


class Guide:
    """Target joints and the move left for one C-arm: its model ``kin``, calibration
    ``T_C_Source`` and base ``T_S_Base``; ``tol_deg`` / ``tol_mm`` the reached tolerances."""

    def __init__(self, kin: CArmKinematics, T_C_Source: RigidTransform, T_S_Base: RigidTransform,
                 tol_deg: float = 1.0, tol_mm: float = 5.0):
        self.kin, self.T_C_Source, self.T_S_Base = kin, T_C_Source, T_S_Base
        self.tol_deg, self.tol_mm = float(tol_deg), float(tol_mm)
        self._T_Base_S = T_S_Base.inverse()

    @classmethod
    def from_config(cls, cfg, T_S_Base: RigidTransform) -> "Guide":
        g = cfg.guidance
        return cls(CArmKinematics(source_to_isocenter_mm=cfg.carm.source_to_isocenter_mm), cfg.carm.T_C_Source,
                   T_S_Base, g.tolerance_deg, g.tolerance_mm)

    def joints_now(self, T_S_C: RigidTransform) -> tuple[CArmJoints, float]:
        """The joints of the tracked C-arm and the model residual (°)."""
        return self.kin.inverse(self._T_Base_S @ T_S_C @ self.T_C_Source)

    def target_joints(self, target: ViewTarget, T_S_P: RigidTransform,
                      T_P_Pre: Optional[RigidTransform] = None) -> CArmJoints:
        """The target's joints with the patient marker at ``T_S_P``: a standard target's ray
        is in the CT (needs the registration ``T_P_Pre``), a stored one on the patient
        marker (needs none). Raises CArmLimitError when out of the C-arm's reach."""
        if target.mode == "return":
            j, _ = self.kin.inverse(self._T_Base_S @ T_S_P @ target.T_P_source)
            return self.kin.limits.check(j)
        if T_P_Pre is None:
            raise ValueError("a standard view needs the CT-to-patient registration")
        T = self._T_Base_S @ T_S_P @ T_P_Pre
        return self.kin.solve(T.apply_vector(target.direction_pre), T @ target.centre_pre)

    def source_pose(self, joints: CArmJoints) -> RigidTransform:
        """``T_S_Source`` of the C-arm at ``joints`` (the model in the tracker frame)."""
        return self.T_S_Base @ self.kin.source_pose(joints)

    def deltas(self, target_j: CArmJoints, now_j: CArmJoints) -> tuple[tuple[JointDelta, ...], CArmJoints]:
        """Per joint, the move left (wig-wag as the isocentre's travel, mm) and the raw
        joint difference (wig-wag in degrees)."""
        d = joint_difference(target_j, now_j)
        radius = self.kin.reach_mm + now_j.inout
        out = []
        for k in JOINTS:
            v = getattr(d, k)
            unit, tol = ("deg", self.tol_deg) if k in ANGLE_JOINTS else ("mm", self.tol_mm)
            if k == "wigwag":
                v = radius * np.radians(v)
            out.append(JointDelta(k, LABELS[k], float(v), unit, tol, bool(abs(v) <= tol),
                                  HINTS[k][0] if v >= 0 else HINTS[k][1]))
        return tuple(out), d

    def reading(self, t: float, side: Optional[str], target: ViewTarget, target_j: CArmJoints,
                T_S_C: RigidTransform, T_pre_source_target=None) -> GuidanceEvent:
        """The GuidanceEvent for the tracked C-arm ``T_S_C`` against ``target_j``."""
        now_j, residual = self.joints_now(T_S_C)
        deltas, raw = self.deltas(target_j, now_j)
        return GuidanceEvent(t, side, target.view, target.mode, "ok", "", deltas,
                             all(x.reached for x in deltas), now_j, target_j, raw, target.shot_id,
                             T_pre_source_target, residual)


def off(t: float, side: Optional[str], target: Optional[ViewTarget], status: str, reason: str) -> GuidanceEvent:
    """A GuidanceEvent that carries no deltas: guidance off or not possible now (``reason``)."""
    return GuidanceEvent(t, side, target.view if target else None, target.mode if target else "off",
                         status, reason, (), False, None, None, None, target.shot_id if target else None)


def follow(joints: CArmJoints, delta: CArmJoints, fraction: float = 1.0) -> CArmJoints:
    """``joints + fraction · delta`` (what moving by the published deltas gives)."""
    a, d = asdict(joints), asdict(delta)
    return replace(joints, **{k: a[k] + fraction * d[k] for k in JOINTS})


__all__ = ["CArmLimitError", "Guide", "ViewTarget", "base_from_reference", "follow", "joint_difference", "off",
           "standard_target", "stored_target", "view_centres"]
