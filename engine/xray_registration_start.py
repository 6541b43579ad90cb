"""Where "Register from X-rays" starts: the best guess of ``T_P_Pre`` the console has; and
with which shots (:func:`choose_shots`: the accepted AP and inlet, else the accepted pair
spanning the widest angle, at least ``MIN_SPREAD_DEG``; ``engine.procedure_xray_registration``
says when).

The start, in order (:func:`best_start`):

1. **The registration in use**, when known (markers, a file, an earlier X-ray registration):
   registering again refines it.
2. **The last known one the session recorded** (``session.registrations``): a registration
   that was cleared since (set unknown) is still the best guess of where the CT lies.
3. **A coarse start from the standard views** (:func:`coarse_start`). The patient lies prone
   and every beam runs anterior → posterior (``engine.views``); a shot the surgeon accepted
   as the AP, inlet or teardrop view was taken along that view's principal ray (in the CT:
   ``engine.views.view_direction`` with the pelvis's axes and inlet tilt of ``guidance``,
   the teardrop along the side's plan) with the C-arm's isocentre on the view's centre
   (``engine.guidance.view_centres``: the pelvis centre and S1 body for the phantom, the
   plans' centre for another CT; the plan's midpoint for the teardrop) — that is how an
   assistant sets a C-arm up. So the rotation maps the views' rays in the CT onto the shots'
   rays on the patient marker (``Rotation.align_vectors``, two rays or more that are not
   parallel), and the translation puts each view's centre on its shot's isocentre (the
   source plus ``carm.source_to_isocenter_mm`` along the ray), least squares, trusting the
   point across the beam (``ACROSS_MM``) more than along it (``ALONG_MM``: the isocentre's
   depth is set by eye). Its error is that of the accepted views: within the view criteria
   (AP and inlet ≤ 3° off, centred within 15 mm) it lies within the registration's
   capture range, and the simulated OR's assistant typically lands within a few mm and
   degrees (README: measured).

Pure numpy/scipy; any thread.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from itertools import combinations
from typing import Mapping, Optional, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from engine.geometry import GeometryError, RigidTransform

MIN_SPREAD_DEG = 20.0   # two accepted shots other than AP + inlet: their beams at least this far apart
ACROSS_MM = 5.0         # how far a view's centre may lie from the shot's principal ray (σ)
ALONG_MM = 30.0         # ... and from the isocentre along it (σ): the C-arm's height by eye
MIN_RAY_ANGLE_DEG = 5.0  # rays closer than this leave the rotation about them unknown


@dataclass(frozen=True, eq=False)
class StartGuess:
    """``T_P_Pre`` to start from, ``method`` ("current", "session", "standard views"), a line
    for the operator and its facts for the journal."""

    T_P_Pre: RigidTransform
    method: str
    text: str
    facts: Mapping = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class ViewRay:
    """One accepted shot for the coarse start: its ``T_P_source`` and the view it was taken
    as: the ray ``direction_pre`` (unit, source → detector) through ``centre_pre`` (CT mm)."""

    shot_id: str
    view: str
    T_P_source: RigidTransform
    direction_pre: np.ndarray
    centre_pre: np.ndarray


def coarse_start(rays: Sequence[ViewRay], source_to_isocenter_mm: float) -> RigidTransform:
    """``T_P_Pre`` from two or more shots of standard views (see the module doc). Raises
    GeometryError when fewer than two rays differ by ``MIN_RAY_ANGLE_DEG``."""
    if len(rays) < 2:
        raise GeometryError("a coarse start needs two shots of standard views")
    d_P = np.array([r.T_P_source.R[:, 2] for r in rays])
    d_pre = np.array([np.asarray(r.direction_pre, float) / np.linalg.norm(r.direction_pre) for r in rays])
    spread = max(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))) for i, a in enumerate(d_P) for b in d_P[i + 1:])
    if spread < MIN_RAY_ANGLE_DEG:
        raise GeometryError(f"the shots' beams span {spread:.1f}° (< {MIN_RAY_ANGLE_DEG:g}°): the rotation "
                            "about them is not known")
    R, _ = Rotation.align_vectors(d_P, d_pre)
    R = R.as_matrix()
    # weighted least squares for t: each centre R c + t near its isocentre, anisotropic
    A, b = np.zeros((3, 3)), np.zeros(3)
    for r, d in zip(rays, d_P):
        along = np.outer(d, d)
        W = (np.eye(3) - along) / ACROSS_MM ** 2 + along / ALONG_MM ** 2
        iso = r.T_P_source.t + source_to_isocenter_mm * d
        A += W
        b += W @ (iso - R @ np.asarray(r.centre_pre, float))
    return RigidTransform.from_rt(R, np.linalg.solve(A, b))


def best_start(current, recorded: Sequence[Mapping], rays: Sequence[ViewRay],
               source_to_isocenter_mm: float) -> StartGuess:
    """The start (module doc): ``current`` the ``RegistrationInfo`` in use, ``recorded`` the
    session's registrations (dicts with ``T_P_Pre`` 4x4 or None, ``method``), ``rays`` the
    accepted standard-view shots. Raises GeometryError when none of the three is possible."""
    if current is not None and current.known:
        return StartGuess(current.T_P_Pre, "current", f"from the registration in use ({current.method})",
                          MappingProxyType({"from_method": current.method, "from_version": current.version}))
    for rec in reversed(list(recorded)):
        if rec.get("T_P_Pre") is not None:
            T = RigidTransform(np.asarray(rec["T_P_Pre"], float))
            return StartGuess(T, "session", f"from the last registration recorded ({rec.get('method')})",
                              MappingProxyType({"from_method": rec.get("method")}))
    T = coarse_start(rays, source_to_isocenter_mm)
    views = " and ".join(f"{r.view} ({r.shot_id})" for r in rays)
    return StartGuess(T, "standard views", f"coarse start from the standard views: {views}",
                      MappingProxyType({"views": {r.shot_id: r.view for r in rays},
                                        "across_mm": ACROSS_MM, "along_mm": ALONG_MM}))


def view_rays(shots: Sequence, plans: Optional[Mapping], centres: Mapping, gcfg) -> list[ViewRay]:
    """:class:`ViewRay` of each ``ShotEvent`` in ``shots`` (anchored, tagged ap / inlet /
    teardrop; the teardrop needs its side's plan; others are left out), with the standard
    view's ray from ``engine.guidance.standard_target`` (``centres``: ``view_centres``)."""
    from engine.guidance import standard_target

    out = []
    for ev in shots:
        plan = (plans or {}).get(ev.side) if ev.view == "teardrop" else None
        if ev.T_P_source is None or ev.view not in ("ap", "inlet", "teardrop") or \
                (ev.view == "teardrop" and plan is None) or (ev.view != "teardrop" and ev.view not in centres):
            continue
        tgt = standard_target(ev.view, plan, centres, gcfg)
        out.append(ViewRay(ev.shot_id, ev.view, RigidTransform(np.asarray(ev.T_P_source, float)),
                           tgt.direction_pre, tgt.centre_pre))
    return out


def beam_angle_deg(a, b) -> float:
    """Angle (degrees) between the principal rays of two ``ShotEvent``s' ``T_P_source``."""
    za, zb = np.asarray(a.T_P_source)[:3, 2], np.asarray(b.T_P_source)[:3, 2]
    return float(np.degrees(np.arccos(np.clip(za @ zb / (np.linalg.norm(za) * np.linalg.norm(zb)), -1.0, 1.0))))


def choose_shots(side: Optional[str], accepted: Mapping[str, Mapping[str, str]], shots: Mapping) -> tuple[list, str]:
    """``(ShotEvents to register with, "")`` or ``([], why not)`` (module doc: "When")."""
    order = ([side] if side in accepted else []) + [s for s in accepted if s != side]
    views: dict[str, list] = {}
    for s in order:
        for view, sid in accepted[s].items():
            ev = shots.get(sid)
            if ev is not None and ev.purpose == "hunting" and all(ev is not e for e in views.get(view, [])):
                views.setdefault(view, []).append(ev)
    usable = {v: [e for e in evs if e.T_P_source is not None and e.overlay_ok] for v, evs in views.items()}
    if usable.get("ap") and usable.get("inlet"):
        return [usable["ap"][0], usable["inlet"][0]], ""
    pool = [e for evs in usable.values() for e in evs]
    pairs = sorted(((beam_angle_deg(a, b), a, b) for a, b in combinations(pool, 2)), key=lambda p: -p[0])
    if pairs and pairs[0][0] >= MIN_SPREAD_DEG:
        return [pairs[0][1], pairs[0][2]], ""
    flagged = [f"{v} {e.shot_id}" for v, evs in views.items() for e in evs if e.T_P_source is None or not e.overlay_ok]
    why = "accept an AP and an inlet shot first (or two shots >= 20° apart)"
    if pairs:
        why += f"; the accepted shots span only {pairs[0][0]:.0f}°"
    if flagged:
        why += f"; flagged or not anchored (retake them): {', '.join(flagged)}"
    return [], why
