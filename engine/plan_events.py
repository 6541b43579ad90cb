"""Immutable events of the planning (``engine.procedure_planning``); the console paints them.

Points are CT (LPS) mm, angles degrees, pixels (u, v) of a slice's image. Times are
seconds on the stack's clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Optional

import numpy as np


@dataclass(frozen=True, eq=False)
class PlanEvent:
    """One side's plan now (published at start and on every change; again once its safe
    diameters are known). ``known`` False: no plan for the side (``reason``). ``source``:
    "ct", "phantom", "file", "picked", "auto", "script"; ``clearance_mm`` as journaled (the
    axis's least distance to the cortical wall's inner face over [20, 90] mm; None: not
    assessed); ``lateral_deg`` / ``caudal_deg`` the S2AI angles in the CT's axes;
    ``length_mm`` entry to target; ``diameters_mm`` {"60": d, "90": d}, the maximum safe
    screw diameters from the entry toward the target (None until the distance map is
    built); ``version`` counts the side's changes; ``details`` the source's facts."""

    t: float
    side: str
    known: bool
    entry: Optional[np.ndarray] = None
    target: Optional[np.ndarray] = None
    source: str = ""
    name: str = ""
    clearance_mm: Optional[float] = None
    lateral_deg: Optional[float] = None
    caudal_deg: Optional[float] = None
    length_mm: Optional[float] = None
    diameters_mm: Optional[Mapping[str, float]] = None
    version: int = 0
    details: Mapping = None
    reason: str = ""


@dataclass(frozen=True, eq=False)
class PlanSlicesEvent:
    """The two reformatted slices through ``side``'s plan (``engine.plan_slices.PlanSlice``:
    image, pixel -> LPS matrix, the plan's marks in pixels, edge labels). ``slices_id``
    names this pair: a click on them is sent back with it (``plan_pick``).
    ``provisional``: the side has no plan yet; the slices run through a default S2AI axis
    from the CT's centre, and the first click makes the plan."""

    t: float
    side: str
    slices: tuple
    slices_id: int
    plan_version: int
    provisional: bool = False


@dataclass(frozen=True, eq=False)
class PlanProgressEvent:
    """A planning task's progress: ``task`` "auto" | "load" | "pick" | "set"; ``fraction``
    0..1; ``done`` at its end, with ``ok`` and ``text`` (the result or why not); ``result``
    the automatic plan's figures (clearance_mm, max_safe_diameter_mm, angles, evaluations,
    seconds) when it found one."""

    t: float
    side: str
    task: str
    fraction: float
    text: str
    done: bool = False
    ok: bool = True
    result: Optional[Mapping] = None


@dataclass(frozen=True, eq=False)
class PlanExportEvent:
    """Plans and achieved trajectories written as Slicer line markups: ``paths`` (one file
    per plan and per achieved trajectory) in ``folder``; ``error`` when it failed (nothing
    half-written: each file is written by a rename)."""

    t: float
    folder: str
    paths: tuple
    error: Optional[str] = None
