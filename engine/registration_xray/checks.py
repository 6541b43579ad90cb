"""Trust checks on a 2D/3D registration result: when must ``T_P_Pre`` not be used?

1. A shot whose similarity at the result is below ``min_similarity``, or more than
   ``max_similarity_gap`` below the best shot's: the DRR does not look like the shot
   (wrong anatomy, wrong side, a shot of something else, a start outside the capture
   range). Similarities are those of the last level (its size and blur).
2. The result on the edge of the search box: the optimum was not found inside it.
3. One shot, or beams that span less than ``min_beam_angle_deg``: the depth along the
   beam is then not determined by the images (``min_beam_angle_deg: 0`` accepts that).
4. With two or more shots: each is registered alone from the joint result (Powell,
   ``check_evals`` evaluations at the last level); if that moves the anatomy by more than
   ``max_disagreement_mm`` in the shot's own image (mm at the anatomy: what that shot
   can see), the shots disagree — a shot's ``T_P_source`` is wrong (the marker moved
   between shots, a tracking glitch) or a shot is of another patient or side.
"""

from __future__ import annotations

import numpy as np

from engine.registration_xray.pose import in_plane_error_mm, target_points
from engine.registration_xray.search import Cost, local_level, optimise_level


def beam_spread_deg(shots) -> float:
    """The largest angle between two shots' principal rays (degrees; 0 for one shot)."""
    z = [s.T_P_source.R[:, 2] for s in shots]
    best = 0.0
    for i in range(len(z)):
        for j in range(i + 1, len(z)):
            best = max(best, float(np.degrees(np.arccos(np.clip(z[i] @ z[j], -1.0, 1.0)))))
    return best


def trust_checks(search, cost, level, shots, x, sims, rng) -> tuple[list[str], list]:
    """(reasons to refuse, per-shot disagreement in mm or None), in the order above."""
    cfg = search.cfg
    reasons = []
    best = max(sims)
    for s, v in zip(shots, sims):
        if v < cfg.min_similarity:
            reasons.append(f"shot {s.name}: similarity {v:.3f} below {cfg.min_similarity:g} "
                           "(the DRR does not match this shot)")
        elif best - v > cfg.max_similarity_gap:
            reasons.append(f"shot {s.name}: similarity {v:.3f} is {best - v:.3f} below the best "
                           f"shot's (> {cfg.max_similarity_gap:g}): it does not match as the others do")
    bound = np.array([cfg.search_mm] * 3 + [cfg.search_deg] * 3)
    edge = np.abs(x) >= 0.98 * bound
    if edge.any():
        reasons.append(f"the result lies at the edge of the search range ({cfg.search_mm:g} mm, "
                       f"{cfg.search_deg:g}°): start closer")
    disagreement = [None] * len(shots)
    spread = beam_spread_deg(shots)
    if spread < cfg.min_beam_angle_deg:
        what = ("one shot" if len(shots) == 1 else f"the shots' beams span {spread:.1f}° "
                f"(< {cfg.min_beam_angle_deg:g}°)")
        reasons.append(f"{what}: the depth along the beam is not determined; add a shot >= 20° apart")
    if len(shots) < 2 or cfg.check_evals <= 0:
        return reasons, disagreement
    pose = search.pose
    T = pose.T_P_Pre(x)
    pts = target_points(pose.centre_pre)
    joint = float(np.mean(sims))
    for i, s in enumerate(shots):
        search.report(f"checking shot {s.name} against the others", joint, x, force=True)
        solo = Cost(search, [cost.levels[i]], [s], cost.step, None)
        xs = optimise_level(search, solo, local_level(level), x, rng, max_evals=cfg.check_evals)
        d = in_plane_error_mm(s.K, s.T_P_source, T, pose.T_P_Pre(xs), pts)
        disagreement[i] = d
        if d > cfg.max_disagreement_mm:
            reasons.append(f"shot {s.name} disagrees with the others: registered alone it moves "
                           f"{d:.1f} mm in its image (> {cfg.max_disagreement_mm:g} mm)")
    return reasons, disagreement

