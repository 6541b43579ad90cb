"""Imperfect hands in the simulated OR: the assistant moving the C-arm, the surgeon holding
the cannula, and how long things take.

Both converge on a goal the way people do: a first move with an error of a few degrees and
millimetres, then corrections, each leaving a random fraction (``shrink``) of the error plus
a little noise (``floor``). With view guidance the assistant follows the console's published
remaining move (``Assistant.follow``: the deltas computed from the *tracked* C-arm, so
they carry the tracking chain's calibration); without it the goal is the truth (the C-arm
joints that give the standard view): in the OR the surgeon reads the error off the preview
and says "a bit more caudal", here the correction is drawn around the true error. The
cannula's goal is the planned entry and direction. Whether the result is good enough is
judged separately (criteria, alignment). Every draw comes from the ``rng`` given (seeded); every move lets its modelled
duration pass through the operator (``elapse``), so phase times look like a procedure.

Units: joints in ° (orbital, angular, wigwag) and mm (lift, inout); the cannula in CT (LPS)
mm. Called from the script's thread.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from engine.geometry import rotation_about
from engine.tracking.carm_kinematics import JOINTS, CArmJoints

ANGLE_JOINTS = ("orbital", "angular")
MM_JOINTS = ("lift", "inout")
MOTION_STEP_S = 0.2          # a move is played as poses this far apart: shorter than drr.still_s,
                             # so the preview renders coarse frames while moving, a still at rest


@dataclass(frozen=True)
class Durations:
    """Modelled durations (s), each drawn uniformly within its range: a C-arm move by the
    assistant (longer for bigger moves), a look at the preview or a shot, an exposure (pedal
    to image on the monitor), a button press, a hand move of the cannula, the drilling."""

    carm_move: tuple = (5.0, 15.0)
    look: tuple = (2.0, 5.0)
    exposure: tuple = (1.0, 2.0)
    button: tuple = (0.5, 1.5)
    hand_move: tuple = (3.0, 8.0)
    drilling: tuple = (30.0, 60.0)

    def draw(self, rng: np.random.Generator, what: str) -> float:
        lo, hi = getattr(self, what)
        return float(rng.uniform(lo, hi))


@dataclass(frozen=True)
class Imprecision:
    """How far off a first move lands (σ per joint or per axis) and what a correction keeps:
    ``shrink`` (range of the error fraction left) and ``floor`` (σ of the new error added)."""

    first_deg: float = 4.0
    first_mm: float = 6.0
    first_wigwag_deg: float = 0.3     # the swivel moves the isocentre ~16 mm per degree
    floor_deg: float = 0.3
    floor_mm: float = 0.8
    floor_wigwag_deg: float = 0.03
    shrink: tuple = (0.25, 0.55)


CARM_IMPRECISION = Imprecision()
EXACT = Imprecision(first_deg=0.0, first_mm=0.0, first_wigwag_deg=0.0, floor_deg=0.0, floor_mm=0.0,
                    floor_wigwag_deg=0.0, shrink=(0.0, 0.0))      # perfect hands (tests, bench)
HAND_IMPRECISION = Imprecision(first_deg=6.0, first_mm=4.0, floor_deg=0.3, floor_mm=0.3, shrink=(0.3, 0.6))


class Assistant:
    """Moves the simulated C-arm (``op.sim_or``) toward target joints or by the guidance's
    deltas, imperfectly."""

    def __init__(self, op, rng: np.random.Generator, durations: Durations = Durations(),
                 imprecision: Imprecision = CARM_IMPRECISION):
        self.op, self.rng, self.durations, self.imp = op, rng, durations, imprecision

    def _sigmas(self, first: bool) -> dict[str, float]:
        i = self.imp
        deg, mm, ww = (i.first_deg, i.first_mm, i.first_wigwag_deg) if first else \
            (i.floor_deg, i.floor_mm, i.floor_wigwag_deg)
        return {**dict.fromkeys(ANGLE_JOINTS, deg), **dict.fromkeys(MM_JOINTS, mm), "wigwag": ww}

    def first_move(self, target: CArmJoints) -> CArmJoints:
        """From wherever the C-arm is to ``target`` give or take the first-move error."""
        s = self._sigmas(True)
        goal = {k: getattr(target, k) + self.rng.normal(0.0, s[k]) for k in JOINTS}
        return self.move_to(replace(target, **goal))

    def correct(self, target: CArmJoints) -> CArmJoints:
        """One correction: the error left shrinks by a random factor, plus noise."""
        s = self._sigmas(False)
        cur = asdict(self.op.sim_or.carm_joints())
        goal = {}
        for k in JOINTS:
            t = getattr(target, k)
            goal[k] = t + (cur[k] - t) * self.rng.uniform(*self.imp.shrink) + self.rng.normal(0.0, s[k])
        return self.move_to(replace(target, **goal))

    def follow(self, delta: CArmJoints, first: bool) -> CArmJoints:
        """Move by the guidance's remaining move ``delta`` (joints; wig-wag in degrees) as a
        person reading it off the display does: a first move lands off by the first-move
        error; a correction leaves a random fraction (``shrink``) of the delta undone, plus
        a little noise (``floor``). With :data:`EXACT` it lands on the delta."""
        s = self._sigmas(first)
        cur, d = asdict(self.op.sim_or.carm_joints()), asdict(delta)
        goal = {}
        for k in JOINTS:
            undone = 0.0 if first else self.rng.uniform(*self.imp.shrink)
            goal[k] = cur[k] + d[k] * (1.0 - undone) + self.rng.normal(0.0, s[k])
        return self.move_to(CArmJoints(**goal))

    def move_to(self, goal: CArmJoints) -> CArmJoints:
        """Drive the joints to ``goal`` (clamped to the limits) smoothly over a duration that
        grows with the move (``Durations.carm_move``), letting the time pass."""
        sim = self.op.sim_or
        goal = sim.kinematics.limits.clamp(goal)
        start = asdict(sim.carm_joints())
        end = asdict(goal)
        size = max(abs(end[k] - start[k]) for k in ANGLE_JOINTS + ("wigwag",)) \
            + 0.1 * max(abs(end[k] - start[k]) for k in MM_JOINTS)
        lo, hi = self.durations.carm_move
        duration = float(np.clip(lo + 0.4 * size + self.rng.uniform(-1.0, 1.0), lo, hi))
        n = max(1, math.ceil(duration / MOTION_STEP_S))
        for i in range(1, n + 1):
            s = 0.5 - 0.5 * math.cos(math.pi * i / n)          # smooth start and stop
            sim.set_carm(**{k: start[k] + s * (end[k] - start[k]) for k in JOINTS})
            self.op.elapse(duration / n)
        return goal


def _perturb_direction(d: np.ndarray, angle_deg: float, rng: np.random.Generator) -> np.ndarray:
    """``d`` turned by ``angle_deg`` about a random axis perpendicular to it."""
    a = rng.normal(size=3)
    a -= (a @ d) * d
    return rotation_about(a / np.linalg.norm(a), angle_deg) @ d


class Hand:
    """The surgeon's hand on the cannula (``op.sim_or``): places its tip near the planned entry
    and its axis near the planned direction, then corrects; drills along its axis."""

    def __init__(self, op, rng: np.random.Generator, durations: Durations = Durations(),
                 imprecision: Imprecision = HAND_IMPRECISION):
        self.op, self.rng, self.durations, self.imp = op, rng, durations, imprecision

    def pose_pre(self) -> tuple[np.ndarray, np.ndarray]:
        """The cannula's true tip (CT mm) and unit drilling axis (CT frame) now."""
        sim, tool = self.op.sim_or, self.op.tool
        T = sim.T_S_Pre().inverse() @ sim.T_S_T()
        return T @ tool.tip_mm, T.apply_vector(tool.n_tool)

    def _set(self, tip, direction) -> None:
        self.op.sim_or.set_tool_pose(tip, direction, frame="pre")
        self.op.elapse(self.durations.draw(self.rng, "hand_move"))

    def park(self, side: str, plan) -> None:
        """Hold the cannula ready beside the patient on ``side`` (out of the X-ray beam while
        the views are found): 250 mm lateral of the planned entry, pointing down."""
        entry, _ = _plan(plan)
        sgn = 1.0 if side == "left" else -1.0              # LPS +x is the patient's left
        self._set(entry + np.array([sgn * 250.0, 60.0, 0.0]), np.array([0.0, -1.0, 0.0]))

    def place(self, plan) -> None:
        """The first placement on the dorsal sacrum, aimed roughly along the plan."""
        entry, d = _plan(plan)
        tip = entry + self.rng.normal(0.0, self.imp.first_mm, 3)
        self._set(tip, _perturb_direction(d, abs(self.rng.normal(0.0, self.imp.first_deg)), self.rng))

    def correct(self, plan) -> None:
        """Move the tip toward the entry and pivot the axis toward the plan, imperfectly."""
        entry, d = _plan(plan)
        tip, axis = self.pose_pre()
        k_tip, k_ang = self.rng.uniform(*self.imp.shrink), self.rng.uniform(*self.imp.shrink)
        tip = entry + (tip - entry) * k_tip + self.rng.normal(0.0, self.imp.floor_mm, 3)
        err = float(np.degrees(np.arccos(np.clip(axis @ d, -1.0, 1.0))))
        turn = np.cross(d, axis)
        new = d if np.linalg.norm(turn) < 1e-12 else rotation_about(turn, err * k_ang) @ d
        self._set(tip, _perturb_direction(new, abs(self.rng.normal(0.0, self.imp.floor_deg)), self.rng))

    def drill(self, length_mm: float) -> float:
        """Advance the drill ``length_mm`` along the cannula's axis over the drilling time
        (``Durations.drilling``), in steps; returns the seconds it took."""
        tip, axis = self.pose_pre()
        duration = self.durations.draw(self.rng, "drilling")
        n = max(1, math.ceil(duration / MOTION_STEP_S))
        for i in range(1, n + 1):
            self.op.sim_or.set_tool_pose(tip + axis * (length_mm * i / n), axis, frame="pre")
            self.op.elapse(duration / n)
        return duration


def _plan(plan) -> tuple[np.ndarray, np.ndarray]:
    entry, target = np.asarray(plan["entry"], float), np.asarray(plan["target"], float)
    return entry, (target - entry) / np.linalg.norm(target - entry)
