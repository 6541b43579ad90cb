"""The one owner of the S2AI plans while the console runs: one plan per side, replaceable.

It starts from the CT's plans (``LoadedCT.plans``: the CT.plans.json sidecar, or the
phantom's own design) or, for a resumed session, the last plan the session journaled for
each side. A plan loaded from a Slicer file, picked on the reformatted slices or computed
automatically is *set* here, once; the procedure journals it (a "plan" record) and everyone
that uses plans reads them here: view guidance (the teardrop looks along the plan), the side
check's midline, the live assessment (the cannula's deviation from the plan), the simulated
OR's cannula placement, the exports and the autopilot.
Points are CT (LPS) mm. Thread-safe: any thread may read or set; listeners are called on
the setting thread (they must only queue or store).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Callable, Mapping, Optional

import numpy as np
from engine.subscribers import Subscribers

SIDES = ("left", "right")
# where a plan came from: the CT's sidecar, the phantom's design, a Slicer file, picked on
# the reformatted slices, the automatic plan, a script (``plan_set``)
SOURCES = ("ct", "phantom", "file", "picked", "auto", "script")


class PlanError(ValueError):
    """A plan that cannot be used: ``side`` and a one-line ``reason``."""

    def __init__(self, side, reason: str):
        self.side, self.reason = side, reason
        super().__init__(f"{side} plan: {reason}" if side else reason)


def _point(p, what: str, side) -> tuple[float, float, float]:
    try:
        a = np.asarray(p, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise PlanError(side, f"{what} must be 3 finite numbers (LPS mm), got {p!r}")
    return tuple(float(v) for v in a)


@dataclass(frozen=True)
class PlanInfo:
    """One side's plan: the screw starts at ``entry`` and points at ``target`` (LPS mm);
    ``source`` one of SOURCES; ``clearance_mm`` the axis's smallest distance to the cortical
    wall's inner face over [20, 90] mm (None: not assessed); ``details`` the source's facts
    (file, diameters, search figures; ``resumed`` when restored from a session);
    ``version`` counts this side's changes (0: the start)."""

    side: str
    entry: tuple[float, float, float]
    target: tuple[float, float, float]
    source: str
    clearance_mm: Optional[float] = None
    name: str = ""
    details: Mapping = field(default_factory=lambda: MappingProxyType({}))
    version: int = 0
    t: float = 0.0

    @property
    def direction(self) -> np.ndarray:
        d = np.subtract(self.target, self.entry)
        return d / np.linalg.norm(d)

    @property
    def length_mm(self) -> float:
        return float(np.linalg.norm(np.subtract(self.target, self.entry)))

    def as_dict(self) -> dict:
        """The CT.plans.json shape (``{"entry", "target", "clearance_mm"}``) the consumers take."""
        out = {"entry": list(self.entry), "target": list(self.target)}
        if self.clearance_mm is not None:
            out["clearance_mm"] = float(self.clearance_mm)
        return out

    def record(self) -> dict:
        """The journal's "plan" record body (JSON-able; points unrounded: a resume is exact)."""
        return {"side": self.side, "entry": list(self.entry), "target": list(self.target), "source": self.source,
                "clearance_mm": None if self.clearance_mm is None else round(float(self.clearance_mm), 3),
                "name": self.name, "details": dict(self.details)}


def make_plan(side: str, entry, target, source: str, clearance_mm=None, name: str = "",
              details: Optional[Mapping] = None, version: int = 0, t: float = 0.0) -> PlanInfo:
    """A validated :class:`PlanInfo`; PlanError with the reason otherwise."""
    if side not in SIDES:
        raise PlanError(None, f"side must be 'left' or 'right', not {side!r}")
    if source not in SOURCES:
        raise PlanError(side, f"source must be one of {', '.join(SOURCES)}, not {source!r}")
    e, g = _point(entry, "entry", side), _point(target, "target", side)
    if np.linalg.norm(np.subtract(g, e)) < 1.0:
        raise PlanError(side, "entry and target are less than 1 mm apart: no direction")
    if clearance_mm is not None:
        clearance_mm = float(clearance_mm)
        if not np.isfinite(clearance_mm):
            clearance_mm = None
    return PlanInfo(side, e, g, source, clearance_mm, str(name or ""),
                    MappingProxyType(dict(details or {})), int(version), float(t))


def initial_plans(ct, session=None) -> tuple[dict[str, PlanInfo], list[str]]:
    """The plans to start with and the problems met: the CT's (``ct.plans``, source "phantom"
    for the built-in phantom, else "ct"), replaced per side by the last plan ``session``
    journaled (``session.plans``: a resumed session goes on with the plans it had)."""
    plans, problems = {}, []
    raw = (getattr(ct, "plans", None) or {}) if ct is not None else {}
    phantom = ct is not None and (ct.volume.meta or {}).get("format") == "phantom"
    for side in SIDES:
        p = raw.get(side) if isinstance(raw, Mapping) else None
        if p is None:
            continue
        try:
            plans[side] = make_plan(side, p["entry"], p["target"], "phantom" if phantom else "ct",
                                    p.get("clearance_mm"), f"S2AI {side} ({'design' if phantom else 'CT.plans.json'})")
        except (PlanError, KeyError, TypeError, AttributeError) as exc:
            problems.append(f"the CT's {side} plan is not usable: {exc}")
    for side, rec in (getattr(session, "plans", None) or {}).items():
        try:
            plans[side] = make_plan(side, rec["entry"], rec["target"], rec["source"], rec.get("clearance_mm"),
                                    rec.get("name", ""), {**dict(rec.get("details") or {}), "resumed": True})
        except (PlanError, KeyError, TypeError) as exc:
            problems.append(f"the session's {side} plan is not usable: {exc}")
    return plans, problems


class CurrentPlans:
    """Holds each side's live :class:`PlanInfo`; ``subscribe(cb)`` hears every change."""

    def __init__(self, plans: Optional[Mapping[str, PlanInfo]] = None, clock: Callable[[], float] = time.monotonic,
                 problems=()):
        self._clock = clock
        self._lock = threading.Lock()
        self._plans: dict[str, PlanInfo] = dict(plans or {})
        self._subs: Subscribers[PlanInfo] = Subscribers()
        self.problems = tuple(problems)          # what the start could not use (said once)

    @classmethod
    def from_loaded(cls, ct, session=None, clock: Callable[[], float] = time.monotonic) -> "CurrentPlans":
        plans, problems = initial_plans(ct, session)
        return cls(plans, clock, problems)

    def get(self, side: str) -> Optional[PlanInfo]:
        with self._lock:
            return self._plans.get(side)

    def snapshot(self) -> dict[str, PlanInfo]:
        with self._lock:
            return dict(self._plans)

    def as_dicts(self) -> dict[str, dict]:
        """side -> ``{"entry", "target"[, "clearance_mm"]}`` (the CT.plans.json shape)."""
        return {s: p.as_dict() for s, p in self.snapshot().items()}

    def set(self, side: str, entry, target, source: str, clearance_mm=None, name: str = "",
            details: Optional[Mapping] = None) -> PlanInfo:
        """Replace ``side``'s plan; returns it. PlanError (nothing changed) for a bad one."""
        with self._lock:
            old = self._plans.get(side)
            info = make_plan(side, entry, target, source, clearance_mm, name, details,
                             (old.version if old else 0) + 1, self._clock())
            self._plans[side] = info
        self._subs.notify(info)
        return info

    def subscribe(self, cb: Callable[[PlanInfo], None]) -> Callable[[], None]:
        return self._subs.add(cb)
