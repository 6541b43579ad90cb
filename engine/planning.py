"""S2AI plans: read from and written to 3D Slicer line markups, or computed from the CT.

A plan is an entry and a target in the CT's LPS mm; the screw starts at the entry and
points at the target. The automatic plan searches the S2AI priors of DESIGN.md (30-40 deg
lateral, 20-30 deg caudal, angles in the CT's axes, so the CT must be upright as a pelvic
CT is) and entry points on the dorsal sacrum around a seed (beside the S1-S2 foramina) for
the largest 90 mm safe diameter, coarse grid first, then a compass search. Any thread may
call these; ``auto_plan`` takes ~0.1-0.5 s on a built ``Assessor``.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.assessment import AssessmentError, Assessor, TrajectoryAssessment
from engine.ct.phantom_plans import trajectory_angles
from engine.markups import MarkupsError, read_line, write_line

__all__ = ["AutoPlan", "MarkupsError", "Plan", "Priors", "auto_plan", "export_plan",
           "export_trajectory", "load_plan", "s2ai_direction", "trajectory_angles"]

_SIDES = ("left", "right")


@dataclass(frozen=True)
class Plan:
    """A trajectory to drill: ``entry`` and ``target`` (LPS mm), a name for files."""

    entry: tuple[float, float, float]
    target: tuple[float, float, float]
    name: str = ""

    @property
    def direction(self) -> np.ndarray:
        d = np.subtract(self.target, self.entry)
        return d / np.linalg.norm(d)

    def to_json(self) -> dict:
        return {"entry": [round(float(v), 3) for v in self.entry],
                "target": [round(float(v), 3) for v in self.target]}


def load_plan(path) -> Plan:
    """The plan in a Slicer line markup: the point labelled "entry" (else the first) is the
    entry. LPS or RAS as the file says. Raises MarkupsError (path, reason)."""
    p0, p1, facts = read_line(path)
    labels = [s.strip().lower() for s in facts["labels"]]
    if labels[1] == "entry" or (labels[0] == "target" and labels[1] != "target"):
        p0, p1 = p1, p0
    if np.linalg.norm(p1 - p0) < 1e-6:
        raise MarkupsError(path, "the line's two points coincide: no direction")
    return Plan(tuple(float(v) for v in p0), tuple(float(v) for v in p1), facts["name"])


def export_plan(path, plan: Plan) -> Path:
    """Write ``plan`` as a Slicer line (LPS, points labelled entry and target)."""
    return write_line(path, plan.name or "S2AI plan", plan.entry, plan.target)


def export_trajectory(path, name: str, entry, direction, length_mm: float = 90.0,
                      description: str = "") -> Path:
    """Write an achieved trajectory as a Slicer line from ``entry`` ``length_mm`` along it."""
    n = np.asarray(direction, np.float64)
    n = n / np.linalg.norm(n)
    e = np.asarray(entry, np.float64)
    return write_line(path, name, e, e + float(length_mm) * n, labels=("entry", "tip"),
                      description=description)


def s2ai_direction(side: str, lateral_deg: float, caudal_deg: float) -> np.ndarray:
    """Unit LPS direction aimed anteriorly, ``lateral_deg`` toward ``side`` from the sagittal
    plane and ``caudal_deg`` below the axial plane (the inverse of ``trajectory_angles``)."""
    if side not in _SIDES:
        raise ValueError(f"side must be 'left' or 'right', not {side!r}")
    lat, cau = np.radians(lateral_deg), np.radians(caudal_deg)
    sx = 1.0 if side == "left" else -1.0          # patient left is +x in LPS
    return np.array([sx * np.cos(cau) * np.sin(lat), -np.cos(cau) * np.cos(lat), -np.sin(cau)])


@dataclass(frozen=True)
class Priors:
    """Where the automatic plan may look (DESIGN.md, "S2AI trajectory priors")."""

    lateral_deg: tuple[float, float] = (30.0, 40.0)
    caudal_deg: tuple[float, float] = (20.0, 30.0)
    entry_radius_mm: float = 8.0      # entry up to this lateral, cranial or caudal of the seed ...
    medial_mm: float = 2.0            # ... and at most this medial (the seed lies 3 mm lateral
                                      # of the foramina: the entry never sits over them)
    length_mm: float = 90.0           # the screw whose safe diameter is maximised
    target_depth_mm: float = 100.0    # the plan's target lies this far along it (CT.plans.json)


@dataclass(frozen=True)
class AutoPlan:
    """The automatic plan of one side and how it was found."""

    side: str
    plan: Plan
    lateral_deg: float
    caudal_deg: float
    clearance_mm: float               # min distance to the wall over [20, length] (signed)
    assessment: TrajectoryAssessment
    evaluations: int
    seconds: float

    def to_json(self) -> dict:
        return {**self.plan.to_json(), "side": self.side, "clearance_mm": round(self.clearance_mm, 2),
                "lateral_deg": round(self.lateral_deg, 2), "caudal_deg": round(self.caudal_deg, 2),
                "max_safe_diameter_mm": self.assessment.by_length(),
                "evaluations": self.evaluations, "seconds": round(self.seconds, 3)}


class _Search:
    """Scores candidates (lateral, caudal, u, w): u lateral and w cranial offsets of the entry."""

    def __init__(self, assessor: Assessor, side: str, seed, aim, priors: Priors):
        self.a, self.side, self.priors = assessor, side, priors
        self.seed = np.asarray(seed, np.float64)
        self.sx = 1.0 if side == "left" else -1.0
        self.aim = None if aim is None else np.asarray(aim, np.float64)
        self.evaluations = 0
        self._surface: dict = {}

    def surface(self, u: float, w: float):
        """The dorsal bone surface met straight anteriorly behind seed + (u, w), or None."""
        key = (round(u, 6), round(w, 6))
        if key not in self._surface:
            start = self.seed + np.array([self.sx * u, 60.0, w])     # 60 mm dorsal, in soft tissue
            self._surface[key] = self.a.find_entry(start, (0.0, -1.0, 0.0))
        return self._surface[key]

    def clamp(self, x):
        lat, cau, u, w = x
        p = self.priors
        return (float(np.clip(lat, *p.lateral_deg)), float(np.clip(cau, *p.caudal_deg)),
                float(np.clip(u, -p.medial_mm, p.entry_radius_mm)),
                float(np.clip(w, -p.entry_radius_mm, p.entry_radius_mm)))

    def score(self, x):
        """(clearance, -angle to the aim) to maximise, and the (entry, direction) or None."""
        self.evaluations += 1
        lat, cau, u, w = x
        s = self.surface(u, w)
        if s is None:
            return (-np.inf, 0.0), None
        n = s2ai_direction(self.side, lat, cau)
        entry = self.a.find_entry(s - 1.0 * n, n)     # where this axis really enters the bone
        if entry is None or np.linalg.norm(entry - s) > 5.0:
            return (-np.inf, 0.0), None
        d = self.a.assess_axis(entry, n, (self.priors.length_mm,)).results[0].min_clearance_mm
        off = 0.0
        if self.aim is not None:
            to_aim = self.aim - entry
            off = -float(np.degrees(np.arccos(np.clip(n @ to_aim / np.linalg.norm(to_aim), -1, 1))))
        return (d, off), (entry, n)


def _compass(search: _Search, x, best, steps, min_steps):
    """Pattern search: try +-step on each coordinate, move on improvement, else halve."""
    steps = list(steps)
    while any(s > m for s, m in zip(steps, min_steps)):
        moved = False
        for i, sign in itertools.product(range(4), (1.0, -1.0)):
            if steps[i] <= min_steps[i]:
                continue
            y = list(x)
            y[i] += sign * steps[i]
            y = search.clamp(y)
            sc, _ = search.score(y)
            if sc > best:
                x, best, moved = y, sc, True
        if not moved:
            steps = [s / 2 for s in steps]
    return x, best


def auto_plan(assessor: Assessor, side: str, entry_seed, aim=None, priors: Priors = Priors(),
              clock=time.perf_counter, progress=None) -> AutoPlan:
    """The S2AI plan of ``side`` with the largest ``priors.length_mm`` safe diameter.

    ``entry_seed``: a point beside the dorsal sacrum, ~3 mm lateral to the S1-S2 foramina
    (LPS mm); the entry is sought up to ``priors.medial_mm`` medial of it and
    ``priors.entry_radius_mm`` lateral, cranial or caudal, on the bone met straight anteriorly;
    ``aim``: the AIIS, which breaks ties toward aiming at it; ``progress(fraction, text)``
    is called now and then on the caller's thread. Raises AssessmentError when no candidate
    meets bone.
    """
    if side not in _SIDES:
        raise ValueError(f"side must be 'left' or 'right', not {side!r}")
    t0 = clock()
    search = _Search(assessor, side, entry_seed, aim, priors)
    p = priors
    r = p.entry_radius_mm
    grid = [(lat, cau, u, w)
            for lat in np.linspace(*p.lateral_deg, 5) for cau in np.linspace(*p.caudal_deg, 5)
            for u in np.linspace(-p.medial_mm, r, 4) for w in np.linspace(-r, r, 5)]
    say = progress or (lambda fraction, text: None)
    scored = []
    for i, x in enumerate(grid):
        if i % 100 == 0:
            say(0.7 * i / len(grid), f"coarse search: {i} of {len(grid)} trajectories")
        scored.append((search.score(x)[0], x))
    scored.sort(key=lambda t: t[0], reverse=True)
    if not scored or not np.isfinite(scored[0][0][0]):
        raise AssessmentError(f"automatic plan ({side}): no trajectory from the seed meets bone")
    span = ((p.lateral_deg[1] - p.lateral_deg[0]) / 4, (p.caudal_deg[1] - p.caudal_deg[0]) / 4,
            (r + p.medial_mm) / 3, r / 2)
    best_x, best = scored[0][1], scored[0][0]
    for k, (sc, x) in enumerate(scored[:3]):    # refine the three best coarse candidates
        say(0.7 + 0.1 * k, f"refining candidate {k + 1} of 3")
        x, sc = _compass(search, x, sc, [s / 2 for s in span], (0.05, 0.05, 0.1, 0.1))
        if sc > best:
            best_x, best = x, sc
    _, (entry, n) = search.score(best_x)
    a = assessor.assess_axis(entry, n)
    say(1.0, f"done: {search.evaluations} trajectories")
    plan = Plan(tuple(float(v) for v in entry), tuple(float(v) for v in entry + p.target_depth_mm * n),
                f"S2AI {side} (automatic)")
    return AutoPlan(side, plan, best_x[0], best_x[1], float(best[0]), a, search.evaluations,
                    clock() - t0)
