"""The simulated procedure: the surgeon's script, run on an :class:`~engine.autopilot.operator.Operator`.

Per side, following ``state()`` (so a side whose AP and inlet were shared from the other
starts at the teardrop): for each view the assistant moves the C-arm toward it. With view
guidance (``guided``, the default, when the operator publishes it: ``op.guidance()``) the
assistant follows the console's remaining move (``Assistant.follow``: first move, then
corrections, imperfect as people are) until the console says the view is reached; the
surgeon then checks the still DRR preview (free: no radiation) and shoots. Unguided, the
assistant moves toward the true joints and the surgeon shoots when the preview looks right
to the eye (the view criterion with a tolerance drawn from ``EYE_TOLERANCE``). An X-ray is
accepted if it meets the objective criterion (``engine.autopilot.criteria``), else rejected
and the hunt goes on. Then the cannula is placed and corrected until the overlays on the
accepted shots agree with the plan (``engine.autopilot.alignment``), drilled
(``start_drilling``, the drill advanced by ``screw_length_mm``, ``drilling_done``: the
predicted and achieved safe diameters the procedure journaled are logged) and verified: a
verification shot in ``verify_view`` — guided, by "Return to" that view's accepted pose
(no hunting, no exposure to find it); unguided, hunted as before — then ``next`` to Done.
Without a registration (``registration.state: unknown``) there is no preview and no
guidance: the first views are hunted with X-rays and, once AP and inlet are accepted, the
CT is registered from them (``engine.autopilot.xray_step``); the rest goes on as above.

Every workflow change goes through ``op.act`` (buttons); nothing here calls the session.
``log`` collects one dict per decision (looks, shots, alignment checks) for autopilot.json.
Runs on the calling thread; raises AutopilotError when a limit is hit.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Optional

import numpy as np

from engine.autopilot.alignment import alignment, drilled_miss, wire_offset_px
from engine.autopilot.assistant import CARM_IMPRECISION, Assistant, Durations, Hand, Imprecision
from engine.autopilot.criteria import view_quality
from engine.autopilot.operator import AutopilotError
from engine.autopilot.xray_step import hunt_with_xrays, register_from_xrays, registered, true_pose_in_ct
from engine.ct.phantom import view_direction, view_target
from engine.geometry import RigidTransform
from engine.tracking.carm_kinematics import CArmJoints, CArmLimitError

VIEWS = ("ap", "inlet", "teardrop")
EYE_TOLERANCE = (0.85, 1.3)       # the surgeon shoots when the preview's score ≤ a draw in this
MAX_MOVES_PER_VIEW = 15
MAX_SHOTS_PER_VIEW = 6
MAX_HAND_CORRECTIONS = 25
MAX_PREVIEW_WAIT_S = 5.0
PARKED = CArmJoints(orbital=0.0, angular=0.0, lift=120.0, wigwag=0.0, inout=20.0)


class ProcedureScript:
    """Both sides of an S2AI procedure. ``plans``: side -> {entry, target, clearance_mm} (CT mm)."""

    def __init__(self, op, plans, rng: np.random.Generator, *, durations: Durations = Durations(),
                 screw_length_mm: float = 80.0, verify_view: str = "teardrop", guided: bool = True,
                 carm_imprecision: Imprecision = CARM_IMPRECISION):
        self.op, self.plans, self.rng, self.d = op, plans, rng, durations
        self.screw_length_mm = float(screw_length_mm)
        self.verify_view = verify_view
        self.guided = guided and callable(getattr(op, "guidance", None))
        self.assistant = Assistant(op, rng, durations, carm_imprecision)
        self.hand = Hand(op, rng, durations)
        self.targets = {"ap": view_target("ap"), "inlet": view_target("inlet")}
        self.log: list[dict] = []

    # -- the whole procedure -----------------------------------------------------------
    def run(self, sides=("left", "right")) -> list[dict]:
        """Park the C-arm, then do each side to Done. Returns ``log``."""
        self.op.sim_or.set_carm(**asdict(PARKED))
        for side in sides:
            self.side(side)
        return self.log

    def side(self, side: str) -> None:
        self.press("select_side", side)
        self.hand.park(side, self.plans[side])    # the cannula to this side, out of the beam
        for _ in range(20):                       # steps of one side; each handler moves on
            st = self.op.state()
            if st.step in VIEWS:
                self.acquire(side, st.step)
                if not registered(self.op) and self.op.state().allowed.get("register_xray", (False,))[0]:
                    register_from_xrays(self, side)
            elif st.step == "drill":
                self.align(side)
                self.drill(side)
            elif st.step == "verify":
                self.press("select_view", self.verify_view)
                if self.guided:
                    self.press("return_to", self.verify_view)    # back to the accepted pose
                self.acquire(side, self.verify_view, verification=True)
                self.press("next")
            elif st.step == "done":
                return
        raise AutopilotError(f"{side} side: the workflow did not reach Done")

    # -- buttons and looks -----------------------------------------------------------------
    def press(self, action: str, arg=None):
        """Press a workflow button if the console enables it (else AutopilotError)."""
        st = self.op.state()
        key = f"{action}:{arg}" if arg is not None and f"{action}:{arg}" in st.allowed else action
        ok, why = st.allowed.get(key, (False, "no such button"))
        if not ok:
            raise AutopilotError(f"{action}{'' if arg is None else ' ' + str(arg)} refused: {why}")
        self.op.elapse(self.d.draw(self.rng, "button"))
        return self.op.act(action, arg)

    def _record(self, kind: str, side: str, view: str, **extra) -> None:
        self.log.append({"t": round(self.op.now(), 3), "event": kind, "side": side, "view": view, **extra})

    def _judge(self, view: str, side: str, K, T_pre_source, image):
        return view_quality(view, K, T_pre_source, image, targets=self.targets, plan=self.plans[side])

    def look(self, side: str, view: str):
        """The surgeon studies the still preview (the C-arm at rest): its criterion."""
        self.op.elapse(self.d.draw(self.rng, "look"))
        waited = 0.0
        while (frame := self.op.preview()) is None:
            if waited >= MAX_PREVIEW_WAIT_S:
                raise AutopilotError(f"no still DRR preview {MAX_PREVIEW_WAIT_S:g} s after the C-arm stopped")
            self.op.elapse(0.5)
            waited += 0.5
        return self._judge(view, side, self.op.preview_K, frame.T_pre_source, frame.image)

    # -- a view ------------------------------------------------------------------------
    def target_joints(self, view: str, side: str) -> CArmJoints:
        """The joints of the exact view (the goal the assistant works toward)."""
        plan = self.plans[side]
        if view == "teardrop":
            entry, target = np.asarray(plan["entry"], float), np.asarray(plan["target"], float)
            d, through = (entry - target) / np.linalg.norm(entry - target), (entry + target) / 2
        else:
            d, through = view_direction(view), self.targets[view]
        try:
            return self.op.sim_or.aim_carm(d, through, apply=False)
        except CArmLimitError as exc:
            raise AutopilotError(f"{side} {view}: out of the C-arm's reach ({exc})") from None

    def acquire(self, side: str, view: str, verification: bool = False) -> str:
        """Find ``view`` (guided or by the preview; by X-rays while not registered), shoot,
        judge; returns the accepted shot's id."""
        if not registered(self.op):
            return hunt_with_xrays(self, side, view)
        if self.guided:
            return self.acquire_guided(side, view, verification)
        goal = self.target_joints(view, side)
        moves = shots = 0
        while True:
            q = self.look(side, view)
            eye = float(self.rng.uniform(*EYE_TOLERANCE))
            self._record("look", side, view, quality=q.to_dict(), eye=round(eye, 3))
            if q.score <= eye:
                sid, shots = self._shot(side, view, verification, shots)
                if sid is not None:
                    return sid
            if moves >= MAX_MOVES_PER_VIEW:
                raise AutopilotError(f"{side} {view}: not found in {moves} C-arm moves")
            (self.assistant.correct if moves else self.assistant.first_move)(goal)
            moves += 1

    def acquire_guided(self, side: str, view: str, verification: bool) -> str:
        """Follow the console's remaining move until the view is reached, check the preview,
        shoot, judge. After a rejected shot the assistant corrects once more (the deltas
        left are within tolerance, but the image said no)."""
        mode = "return" if verification else "standard"
        moves = shots = 0
        moved = True                  # since the last shot
        while True:
            g = self.op.guidance()
            if g is None or g.view != view or g.mode != mode or g.status != "ok":
                why = "no guidance" if g is None else (g.reason or f"guidance is for {g.view} ({g.mode})")
                raise AutopilotError(f"{side} {view}: {why}")
            if g.reached and moved:
                moved = False
                q = self.look(side, view)
                self._record("look", side, view, quality=q.to_dict(), guidance=guidance_dict(g))
                sid, shots = self._shot(side, view, verification, shots)
                if sid is not None:
                    return sid
            if moves >= MAX_MOVES_PER_VIEW:
                raise AutopilotError(f"{side} {view}: not reached in {moves} C-arm moves")
            self.assistant.follow(g.joints_delta, first=moves == 0)
            moves, moved = moves + 1, True
            self.op.elapse(self.d.draw(self.rng, "look"))            # reading the display again
            self._record("move", side, view, move=moves, guidance=guidance_dict(self.op.guidance()))

    def _shot(self, side: str, view: str, verification: bool, shots: int,
              limit: int = MAX_SHOTS_PER_VIEW) -> tuple[Optional[str], int]:
        """Shoot; (the accepted shot's id or None, the rejected shots so far)."""
        sid = self.shoot(side, view, verification)
        if sid is None:
            shots += 1
            if shots >= limit:
                raise AutopilotError(f"{side} {view}: {shots} shots rejected")
        return sid, shots

    def answer(self, side: str, st):
        """Answer the console's question before an exposure, as the surgeon would: the side
        being worked on; a cannula on the other side is seen and the X-ray taken anyway
        (the cannula is parked; the warning is logged)."""
        q = st.confirm
        self._record("question", side, st.step or "-", kind=q.kind, text=q.text)
        self.op.elapse(self.d.draw(self.rng, "button"))
        return self.op.act("confirm", side if q.kind == "choose_side" else "capture")

    def shoot(self, side: str, view: str, verification: bool) -> Optional[str]:
        """Capture, study the shot, accept it if it meets the criterion (else reject);
        returns the shot id when accepted."""
        st = self.press("capture")
        for _ in range(2):                        # at most: which side, then a side check
            if st.confirm is None:
                break
            st = self.answer(side, st)
        sid = st.pending
        shot = self.op.shot(sid) if sid else None
        if shot is None:
            raise AutopilotError(f"{side} {view}: the capture left no pending shot")
        self.op.elapse(self.d.draw(self.rng, "exposure") + self.d.draw(self.rng, "look"))
        extra = {}
        T_pre_source = shot.T_pre_source
        if T_pre_source is None and not registered(self.op):       # judged by the image itself
            T_pre_source, extra["judged"] = true_pose_in_ct(self.op, shot), "image (not registered)"
        if not shot.overlay_ok or T_pre_source is None:
            ok, extra["flagged"] = False, list(shot.reasons) or ["not anchored"]
        else:
            q = self._judge(view, side, shot.K, T_pre_source, shot.display)
            ok, extra["quality"] = q.ok, q.to_dict()
            if verification:
                tool_T, patient_T = self.op.tracked("tool"), self.op.tracked("patient")
                miss = drilled_miss(shot, tool_T, patient_T, self.op.tool, self.plans[side], self.screw_length_mm)
                extra["drilled_miss"] = miss.to_dict()
                extra["wire"] = self.wire_check(shot, tool_T, patient_T)
        self.press("accept" if ok else "reject")
        self._record("shot", side, view, shot=sid, accepted=ok, purpose=shot.purpose, **extra)
        return sid if ok else None

    def wire_check(self, shot, tool_T, patient_T) -> dict:
        """On a verification shot: where the K-wire's shadow lies against the trajectory
        drawn from the tracked cannula (the wire behind the tip, detector pixels)."""
        from engine.augmentation import trajectory_overlay

        if tool_T is None or patient_T is None:
            return {"seen": False, "reason": "cannula or patient marker not tracked"}
        ov = trajectory_overlay(shot.K, shot.image.shape, RigidTransform(shot.T_P_source), tool_T, patient_T,
                                self.op.tool, length_mm=-150.0, samples=31)
        off, n = wire_offset_px(shot.image, ov.axis)
        return {"seen": off is not None, "offset_px": None if off is None else round(off, 3), "steel_px": n}

    # -- the cannula -------------------------------------------------------------------
    def align(self, side: str) -> None:
        """Place the cannula, then correct it until the overlays on the accepted shots
        meet the plan (``alignment``)."""
        acc = self.op.state().accepted[side]
        shots = [self.op.shot(acc[v]) for v in VIEWS]
        if any(s is None or s.T_P_source is None for s in shots):
            raise AutopilotError(f"{side}: an accepted shot has no anchored pose for the overlay")
        plan = self.plans[side]
        self.hand.place(plan)
        for i in range(MAX_HAND_CORRECTIONS + 1):
            self.op.elapse(self.d.draw(self.rng, "look"))
            tool, patient = self.op.tracked("tool"), self.op.tracked("patient")
            if tool is None or patient is None:
                raise AutopilotError(f"{side}: cannula or patient marker not tracked")
            a = alignment(shots, tool, patient, self.op.tool, plan)
            self._record("alignment", side, "drill", check=i, **a.to_dict())
            if a.ok:
                return
            self.hand.correct(plan)
        raise AutopilotError(f"{side}: cannula not aligned in {MAX_HAND_CORRECTIONS} corrections")

    def drill(self, side: str) -> None:
        self.press("start_drilling")
        took = self.hand.drill(self.screw_length_mm)
        self._record("drilled", side, "drill", length_mm=self.screw_length_mm, seconds=round(took, 1))
        st = self.press("drilling_done")
        sd = (st.safe_diameters or {}).get(side) or {}
        self._record("safe_diameter", side, "drill", predicted_mm=_plain(sd.get("predicted")),
                     achieved_mm=_plain(sd.get("achieved")))


def _plain(d):
    return None if d is None else {str(k): float(v) for k, v in d.items()}


def guidance_dict(g) -> dict:
    """A GuidanceEvent for autopilot.json: status, reached, the move left per joint."""
    if g is None:
        return {"status": "none"}
    return {"status": g.status, "mode": g.mode, "reached": bool(g.reached),
            "deltas": {d.joint: round(d.delta, 3) for d in g.deltas}, "units": {d.joint: d.unit for d in g.deltas}}
