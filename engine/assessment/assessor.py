"""Maximum safe screw diameter along a trajectory, for one CT, as often as the console asks.

A screw of length L starts at the entry and runs along the unit axis n. With ``d(x)`` the
signed distance (mm) from x to the cortical wall's inner face (positive in the cancellous
core), its maximum safe diameter is ``2 * max(0, min d(entry + s n))`` over s in
[``exclude_mm``, L], sampled every <= ``step_mm`` with both ends included (DESIGN.md,
"assess"). Frames: CT (LPS) mm. An :class:`Assessor` is immutable after construction;
any thread may query it, and the numba kernels release the GIL, so the console can run it
off the GUI thread at the cannula's rate (a live query, entry search and two screws, takes
~0.1-0.3 ms after the first call of a process, which loads the compiled kernels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from engine.assessment import kernels as K
from engine.assessment.mask import AssessmentError, MaskParams
from engine.assessment.distance_map import DistanceMap


@dataclass(frozen=True)
class LengthResult:
    """One screw length's verdict; distances in mm, points in LPS mm."""

    length_mm: float
    max_safe_diameter_mm: float
    narrowest_at_mm: float          # s of the narrowest point, from the entry
    min_clearance_mm: float         # signed min of d: < 0 means the axis itself enters the wall
    narrowest_point: tuple[float, float, float]
    beyond_ct: bool                 # part of the screw lies outside the CT (counted as no bone)

    @property
    def breach(self) -> bool:
        return self.max_safe_diameter_mm <= 0.0

    def to_json(self) -> dict:
        return {"length_mm": self.length_mm,
                "max_safe_diameter_mm": round(self.max_safe_diameter_mm, 3),
                "narrowest_at_mm": round(self.narrowest_at_mm, 2),
                "min_clearance_mm": round(self.min_clearance_mm, 3),
                "narrowest_point_mm": [round(v, 3) for v in self.narrowest_point],
                "breach": self.breach, "beyond_ct": self.beyond_ct}


@dataclass(frozen=True)
class TrajectoryAssessment:
    """The screws of each length from ``entry`` along ``direction`` (unit, LPS)."""

    entry: tuple[float, float, float]
    direction: tuple[float, float, float]
    results: tuple[LengthResult, ...]

    def by_length(self) -> dict[str, float]:
        """``{"60": d, "90": d}``: the report's ``max_safe_diameter_mm`` (report/1)."""
        return {f"{r.length_mm:g}": round(r.max_safe_diameter_mm, 2) for r in self.results}


def _vec3(v, what: str) -> np.ndarray:
    a = np.asarray(v, np.float64).reshape(-1)
    if a.shape != (3,):
        raise AssessmentError(f"{what} must be 3 numbers (x, y, z in mm)")
    if not np.isfinite(a).all():
        raise AssessmentError(f"{what} must be finite numbers")
    return a


def unit_axis(entry, target) -> tuple[np.ndarray, np.ndarray]:
    """(entry, unit direction entry -> target) as float64; AssessmentError if degenerate."""
    e, t = _vec3(entry, "entry"), _vec3(target, "target")
    norm = float(np.linalg.norm(t - e))
    if norm < 1e-6:
        raise AssessmentError("entry and target are the same point: no direction")
    return e, (t - e) / norm


def unit_direction(direction) -> np.ndarray:
    """``direction`` normalised; AssessmentError if it is not 3 finite numbers or is zero."""
    n = _vec3(direction, "direction")
    norm = float(np.linalg.norm(n))
    if norm < 1e-9:
        raise AssessmentError("direction must not be zero")
    return n / norm


class Assessor:
    """Safe-diameter queries on one CT's distance map (``DistanceMap``).

    ``cortex_mm``, ``exclude_mm``, ``step_mm``, ``lengths_mm`` and ``entry_search_mm`` as in
    ``AssessmentConfig`` (``from_config`` takes them from there).
    """

    def __init__(self, dmap: DistanceMap, cortex_mm: float = 2.0, exclude_mm: float = 20.0,
                 step_mm: float = 0.25, lengths_mm=(60.0, 90.0), entry_search_mm: float = 150.0):
        if not 0 < step_mm <= 0.25:
            raise ValueError(f"step_mm must be in (0, 0.25], not {step_mm}")
        self.dmap = dmap
        self.cortex_mm = float(cortex_mm)
        self.exclude_mm = float(exclude_mm)
        self.step_mm = float(step_mm)
        self.lengths_mm = tuple(float(v) for v in lengths_mm)
        self.entry_search_mm = float(entry_search_mm)
        self._A = dmap.lps_to_crop()
        self._sp = np.ascontiguousarray(dmap.spacing, np.float64)
        lo, hi = dmap.ct_bounds()
        self._lo, self._hi = np.ascontiguousarray(lo), np.ascontiguousarray(hi)
        self._args = (dmap.sd, dmap.feat, self._A, self._sp, self._lo, self._hi, dmap.band_mm)

    @classmethod
    def from_config(cls, dmap: DistanceMap, a) -> "Assessor":
        return cls(dmap, a.cortex_mm, a.exclude_mm, a.step_mm, a.lengths_mm, a.entry_search_mm)

    @classmethod
    def for_volume(cls, volume, a, cache_dir=None, threads: int = 2,
                   ct_hash: str | None = None) -> "Assessor":
        """Load the CT's cached map (or build and cache it; seconds) and wrap it.

        ``a``: ``AssessmentConfig``; ``ct_hash``: the CT's ``content_hash()`` if known.
        """
        from engine.assessment.cache import load_or_build

        dmap, _ = load_or_build(volume, MaskParams.from_config(a), cache_dir, threads,
                                ct_hash=ct_hash)
        return cls.from_config(dmap, a)

    def wall_distance(self, points) -> np.ndarray:
        """d (mm) at LPS points (N, 3): signed distance to the wall's inner face (+ in the core)."""
        p = np.ascontiguousarray(np.atleast_2d(points), np.float64)
        out = np.empty(len(p), np.float64)
        beyond = np.empty(len(p), np.int8)
        K.sample_points(*self._args, p, out, beyond)
        return out - self.cortex_mm

    def in_bone(self, points) -> np.ndarray:
        """Whether LPS points (N, 3) lie in the bone mask (inside the outer surface)."""
        return self.wall_distance(points) + self.cortex_mm > 0

    def _one(self, e, n, length: float) -> LengthResult:
        if length <= self.exclude_mm:
            raise AssessmentError(f"screw length {length:g} mm must exceed the {self.exclude_mm:g} mm "
                                  "that are not assessed")
        count = int(math.ceil((length - self.exclude_mm) / self.step_mm - 1e-9)) + 1
        m, s, beyond = K.line_minimum(*self._args, e, n, self.exclude_mm, length, count)
        d = float(m) - self.cortex_mm
        p = e + s * n
        return LengthResult(float(length), 2.0 * max(0.0, d), float(s), d,
                            tuple(float(v) for v in p), bool(beyond))

    def assess_axis(self, entry, direction, lengths=None) -> TrajectoryAssessment:
        """Screws from ``entry`` along ``direction`` (normalised here)."""
        e, n = _vec3(entry, "entry"), unit_direction(direction)
        return TrajectoryAssessment(tuple(e), tuple(n), tuple(
            self._one(e, n, float(L)) for L in (lengths or self.lengths_mm)))

    def assess(self, entry, target, lengths=None) -> TrajectoryAssessment:
        """Screws from ``entry`` pointing at ``target`` (a plan, CT mm)."""
        e, n = unit_axis(entry, target)
        return self.assess_axis(e, n, lengths)

    def find_entry(self, tip, direction) -> np.ndarray | None:
        """Where the axis ``tip + s n`` meets the bone surface (LPS), or None.

        A tip outside bone: the first surface point ahead within ``entry_search_mm``; a tip
        in bone (drilling): where its axis entered, behind it.
        """
        t, n = _vec3(tip, "tip"), unit_direction(direction)
        s = K.find_entry(*self._args, t, n, self.step_mm, self.entry_search_mm)
        return None if math.isnan(s) else t + s * n

    def assess_from_tip(self, tip, direction, lengths=None) -> TrajectoryAssessment | None:
        """The live (or achieved) trajectory: entry from :meth:`find_entry`, then the screws.

        None when the axis meets no bone within reach.
        """
        entry = self.find_entry(tip, direction)
        if entry is None:
            return None
        return self.assess_axis(entry, direction, lengths)


def achieved_diameters(assessor: Assessor, tip, axis) -> dict[str, float] | None:
    """Table I's "max safe diameter" of an achieved trajectory: ``{"60": d, "90": d}`` (mm).

    ``tip`` and ``axis`` (unit, toward where it drilled) in CT (LPS) mm; the screw starts
    where that axis entered the bone. None when the axis meets no bone.
    """
    a = assessor.assess_from_tip(tip, axis)
    return None if a is None else a.by_length()
