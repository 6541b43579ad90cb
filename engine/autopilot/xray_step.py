"""The autopilot's surgeon without a registration: X-rays to find the first views, then
"Register from X-rays", judged like a surgeon, compared with the simulated truth.

With ``registration.state: unknown`` (``config/demo_unregistered.yaml``) the console has no
DRR preview and no guidance until the CT is registered, so the first side's AP and inlet
are found as without navigation (:func:`hunt_with_xrays`): the assistant moves the C-arm
toward the view, an X-ray is taken, judged and accepted or rejected, corrected, shot again.
A shot is judged by what its image shows — the view criteria at the pose the image was
really taken from, the recorded ``T_P_source`` on the simulated OR's true registration, as a
surgeon judges the picture itself; the registration is what the script lacks, not the eye.

Once AP and inlet are accepted the console allows "Register from X-rays"
(:func:`register_from_xrays`): the surgeon presses it, waits while it computes (the real
seconds it took pass on the simulated clock too), studies each shot's edge overlay and
checkerboard, and accepts only a result the console calls trusted (the trust checks passed,
every shot's similarity at or above ``registration_xray.min_similarity``); otherwise it is
rejected and the procedure cannot go on with navigation (AutopilotError). The truth is
never used for that decision; it is logged beside it (target error at the S2AI corridors
and at points 40-70 mm around the anatomy, the pose distance, for the start and the result)
for autopilot.json. Runs on the script's thread.
"""

from __future__ import annotations

import numpy as np

from engine.autopilot.calibration_truth import registration_truth
from engine.autopilot.operator import AutopilotError
from engine.geometry import RigidTransform, pose_distance

MAX_XRAYS_PER_VIEW = 12           # without navigation: 8 ± 4.5 per view (FluoroSim, DESIGN.md)


def registered(op) -> bool:
    """Whether the console shows a known registration (an operator without ``registered``: yes)."""
    return op.registered() if callable(getattr(op, "registered", None)) else True


def true_pose_in_ct(op, shot) -> np.ndarray | None:
    """The shot's source pose in the CT on the true registration (4x4), None when not anchored."""
    if shot.T_P_source is None:
        return None
    return (op.sim_or.T_P_Pre_true.inverse() @ RigidTransform(np.asarray(shot.T_P_source))).matrix


def hunt_with_xrays(script, side: str, view: str) -> str:
    """Find ``view`` with X-rays alone; returns the accepted shot's id (AutopilotError after
    ``MAX_XRAYS_PER_VIEW`` rejected shots)."""
    goal = script.target_joints(view, side)
    script.assistant.first_move(goal)
    shots = 0
    while True:
        sid, shots = script._shot(side, view, False, shots, limit=MAX_XRAYS_PER_VIEW)
        if sid is not None:
            return sid
        script.assistant.correct(goal)


def _errors(sim, T: RigidTransform, centre, plans) -> dict:
    from engine.registration_xray.pose import target_error_mm, target_points

    true = sim.T_P_Pre_true
    mm, deg = pose_distance(T, true)
    return {"target_error_mm": round(target_error_mm(T, true, target_points(centre)), 4),
            "distance_mm": round(mm, 4), "angle_deg": round(deg, 5),
            "corridor_tre_max_mm": registration_truth(sim, T, plans)["corridor_tre_max_mm"]}


def register_from_xrays(script, side: str) -> dict:
    """Press "Register from X-rays", wait, judge, accept or reject (module doc); returns the
    ``xray_registration`` decision (also logged)."""
    op, cfg = script.op, script.op.stack.cfg
    script.press("register_xray")
    ev = op.wait_xray_registration()
    snap = getattr(op, "screenshot", None)
    if snap is not None:                                     # the console's: the result before the decision
        snap("xray_registration_result")
    op.elapse(float(ev.seconds or 0.0))                      # the surgeon waited while it computed
    for _ in ev.reviews:
        op.elapse(script.d.draw(script.rng, "look"))         # ... and studies each shot's overlay
    looks_right = bool(ev.reviews) and all(r.similarity >= cfg.registration_xray.min_similarity for r in ev.reviews)
    ok = ev.status == "done" and ev.trusted and looks_right
    decision = {"status": ev.status, "accepted": ok, "trusted": bool(ev.trusted), "reasons": list(ev.reasons),
                "message": ev.message, "shot_ids": list(ev.shot_ids), "start": ev.start, "start_text": ev.start_text,
                "similarity": None if ev.similarity is None else round(float(ev.similarity), 4),
                "seconds": None if ev.seconds is None else round(float(ev.seconds), 3),
                "moved_mm": None if ev.moved_mm is None else round(float(ev.moved_mm), 3),
                "shots": [{"shot": r.shot_id, "view": r.view, "similarity": round(r.similarity, 4),
                           "disagreement_mm": None if r.disagreement_mm is None else round(r.disagreement_mm, 3)}
                          for r in ev.reviews]}
    if ev.T_P_Pre is not None:
        d = ev.details
        centre = np.asarray(d["centre_pre_mm"], float)
        start = RigidTransform(np.asarray(d["start"]["T_P_Pre"], float))
        decision["T_P_Pre"] = RigidTransform(np.asarray(ev.T_P_Pre)).to_list()
        decision["truth"] = {"start": _errors(op.sim_or, start, centre, script.plans),
                             "result": _errors(op.sim_or, RigidTransform(np.asarray(ev.T_P_Pre)), centre, script.plans)}
    if ev.status == "done":
        script.press("accept_xray_registration" if ok else "reject_xray_registration")
    script._record("xray_registration", side, "-", **decision)
    if not ok:
        raise AutopilotError(f"registration from X-rays not accepted: {ev.message}")
    return decision
