"""One level's search: the cost (mean similarity of the shots at a pose), the optimisers
(CMA-ES for the capture range, Powell to refine), progress reports and cancelling.

Used by :func:`engine.registration_xray.register_xray` and by the trust checks (which
search single shots with the same cost). One thread: the caller's.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.optimize import minimize

from engine.config import XrayRegLevel
from engine.drr.view import View
from engine.geometry import GeometryError, RigidTransform
from engine.registration_xray.cmaes import cmaes_minimize
from engine.registration_xray.similarity import ShotLevel, line_integrals, make_level

# an optimiser stops when its steps are this fraction of the level's pixel at the anatomy
TOL_PIXELS = 0.05


class RegistrationCancelled(Exception):
    """``cancel()`` returned True; nothing was produced."""


@dataclass(frozen=True)
class Progress:
    """Where a registration is: ``stage`` (one line for the operator), ``fraction`` of the
    evaluation budget spent (0..1), the best ``similarity`` so far and its ``T_P_Pre``."""

    stage: str
    fraction: float
    evaluations: int
    similarity: float
    T_P_Pre: RigidTransform


def level_shots(shots: Sequence, level: XrayRegLevel) -> list[ShotLevel]:
    """Each ``XrayShot`` prepared for one level (``GeometryError`` naming the shot)."""
    out = []
    for s in shots:
        L, valid = line_integrals(s.image, s.kind, s.mask)
        try:
            out.append(make_level(L, valid, s.K, level.size_px, level.blur_px, level.gradient_weight))
        except GeometryError as exc:
            raise GeometryError(f"shot {s.name}: {exc}") from None
    return out


class Cost:
    """-(mean similarity) of the shots at parameter vectors; counts, reports, cancels."""

    def __init__(self, search: Search, level_shots: list[ShotLevel], shots, step_mm: float,
                 stage: str | None):
        """``stage`` None: a side search (the trust checks) that reports no progress of
        its own, so the operator keeps seeing the joint result."""
        self.search, self.levels, self.shots, self.step = search, level_shots, shots, step_mm
        self.stage = stage
        self.best = (np.inf, None)
        # a level's pixel at the anatomy (mm): the scale of what this level can resolve
        c = search.pose.centre_P
        self.pixel_mm = float(np.mean([(s.T_P_source.inverse() @ c)[2] / math.sqrt(lv.K[0, 0] * lv.K[1, 1])
                                       for lv, s in zip(level_shots, shots)]))

    def per_shot(self, x) -> list[float]:
        T_P_Pre = self.search.pose.T_P_Pre(x)
        inv = T_P_Pre.inverse()
        sims = []
        for lv, s in zip(self.levels, self.shots):
            view = View.create(lv.K, lv.width, lv.height, inv @ s.T_P_source)
            sims.append(lv.similarity(self.search.projector.render(view, step_mm=self.step).raw))
        return sims

    def __call__(self, x) -> float:
        self.search.tick()
        f = -float(np.mean(self.per_shot(x)))
        if f < self.best[0]:
            self.best = (f, np.array(x, dtype=np.float64))
        if self.stage is not None:
            self.search.report(self.stage, -self.best[0], self.best[1])
        return f


class Search:
    """The state of one registration: projector, pose parameters, config, evaluation
    count against the budget, progress throttle (10 Hz) and cancel flag."""

    def __init__(self, projector, pose, cfg, budget, progress, cancel, clock):
        self.projector, self.pose, self.cfg = projector, pose, cfg
        self.budget, self.progress, self.cancel, self.clock = budget, progress, cancel, clock
        self.evals = 0
        self._last_report = -np.inf

    def tick(self) -> None:
        if self.cancel is not None and self.cancel():
            raise RegistrationCancelled("registration cancelled")
        self.evals += 1

    def report(self, stage: str, sim: float, x, force: bool = False) -> None:
        if self.progress is None or x is None:
            return
        now = self.clock()
        if force or now - self._last_report >= 0.1:
            self._last_report = now
            self.progress(Progress(stage, min(1.0, self.evals / self.budget), self.evals,
                                   float(sim), self.pose.T_P_Pre(x)))


def optimise_level(search: Search, cost: Cost, level: XrayRegLevel, x0: np.ndarray,
                   rng: np.random.Generator, max_evals: int | None = None) -> np.ndarray:
    """The best parameters found at one level from ``x0`` (within the search box)."""
    cfg = search.cfg
    bound = np.array([cfg.search_mm] * 3 + [cfg.search_deg] * 3)
    max_evals = level.max_evals if max_evals is None else max_evals
    if level.optimiser == "cmaes":
        r = cmaes_minimize(cost, x0, level.sigma, lower=-bound, upper=bound, max_evals=max_evals,
                           rng=rng, popsize=cfg.popsize, tol_x=TOL_PIXELS * cost.pixel_mm)
        return r.x
    n = x0.size
    r = minimize(cost, x0, method="Powell", bounds=list(zip(-bound, bound)),
                 options={"maxfev": max_evals, "xtol": TOL_PIXELS * cost.pixel_mm, "ftol": 1e-6,
                          "direc": np.eye(n) * level.sigma})
    return r.x if r.fun <= cost.best[0] else cost.best[1]


def local_level(level: XrayRegLevel) -> XrayRegLevel:
    """``level`` refined with Powell from a nearby start (the trust checks' searches)."""
    return dataclasses.replace(level, optimiser="powell", sigma=min(level.sigma, 1.0))
