"""``register_xray``: find the ``T_P_Pre`` whose DRRs match X-rays of known source pose.

Coarse to fine over ``cfg.levels`` (``engine.config.RegistrationXray``): at each level
every shot is area-averaged to the level's size and compared with a mono DRR rendered at
the level's step (:mod:`.similarity`); the optimiser (CMA-ES for the capture range,
Powell to refine) maximises the mean similarity over the shots in the six parameters of
:mod:`.pose` (mm and degrees about the anatomy's centre). Then the trust checks
(:mod:`.checks`) decide whether the result may be used.

Threads: call from a worker thread, never the GUI thread (seconds of CPU on
``threads`` numba threads). ``progress(Progress)`` and ``cancel()`` are called on that
thread, ``cancel`` before every evaluation: returning True raises
:class:`RegistrationCancelled` within one evaluation (a few ms to ~30 ms).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np
from scipy.optimize import minimize

from engine.config import RegistrationXray, XrayRegLevel
from engine.ct.volume import Volume
from engine.drr.projector import Projector
from engine.drr.view import View
from engine.geometry import GeometryError, RigidTransform
from engine.registration_xray.cmaes import cmaes_minimize
from engine.registration_xray.pose import CentredPose, anatomy_centre, target_error_mm, target_points
from engine.registration_xray.shots import XrayShot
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


@dataclass(frozen=True)
class ShotResult:
    """Per shot: ``similarity`` at the result (last level); ``disagreement_mm``: how far
    registering this shot alone moves the anatomy in its own image (None: not checked)."""

    name: str
    similarity: float
    disagreement_mm: Optional[float] = None


@dataclass(frozen=True, eq=False)
class XrayRegistrationResult:
    """The outcome. ``accepted`` False: ``reasons`` say why ``T_P_Pre`` must not be used.
    ``moved_mm``: target error between the start and the result (points 40-70 mm around
    ``centre_pre``, the anatomy's centre in the CT frame)."""

    T_P_Pre: RigidTransform
    T_P_Pre_init: RigidTransform
    similarity: float
    shots: tuple[ShotResult, ...]
    seconds: float
    evaluations: int
    accepted: bool
    reasons: tuple[str, ...]
    moved_mm: float
    centre_pre: np.ndarray
    levels: tuple[dict, ...] = field(default=())

    def to_dict(self) -> dict:
        """JSON-ready: the ``register/1`` fields of method "xray" (DESIGN.md) plus the start,
        the checks' verdict and the per-level log, for the CLI and the session journal."""
        return {"schema": "register/1", "method": "xray", "T_P_Pre": self.T_P_Pre.to_list(),
                "similarity": round(self.similarity, 6), "seconds": round(self.seconds, 3),
                "accepted": self.accepted, "reasons": list(self.reasons),
                "evaluations": self.evaluations, "moved_mm": round(self.moved_mm, 3),
                "T_P_Pre_init": self.T_P_Pre_init.to_list(),
                "centre_pre_mm": [round(float(v), 3) for v in self.centre_pre],
                "shots": [{"name": s.name, "similarity": round(s.similarity, 6),
                           "disagreement_mm": None if s.disagreement_mm is None
                           else round(s.disagreement_mm, 3)} for s in self.shots],
                "levels": [{k: round(v, 4) if isinstance(v, float) else v for k, v in lv.items()}
                           for lv in self.levels]}


def _level_shots(shots: Sequence[XrayShot], level: XrayRegLevel) -> list[ShotLevel]:
    out = []
    for s in shots:
        L, valid = line_integrals(s.image, s.kind, s.mask)
        try:
            out.append(make_level(L, valid, s.K, level.size_px, level.blur_px, level.gradient_weight))
        except GeometryError as exc:
            raise GeometryError(f"shot {s.name}: {exc}") from None
    return out


class _Cost:
    """-(mean similarity) of the shots at parameter vectors; counts, reports, cancels."""

    def __init__(self, run: "_Run", level_shots: list[ShotLevel], shots, step_mm: float,
                 stage: str | None):
        """``stage`` None: a side search (the trust checks) that reports no progress of
        its own, so the operator keeps seeing the joint result."""
        self.run, self.levels, self.shots, self.step = run, level_shots, shots, step_mm
        self.stage = stage
        self.best = (np.inf, None)
        # a level's pixel at the anatomy (mm): the scale of what this level can resolve
        c = run.pose.centre_P
        self.pixel_mm = float(np.mean([(s.T_P_source.inverse() @ c)[2] / np.sqrt(lv.K[0, 0] * lv.K[1, 1])
                                       for lv, s in zip(level_shots, shots)]))

    def per_shot(self, x) -> list[float]:
        T_P_Pre = self.run.pose.T_P_Pre(x)
        inv = T_P_Pre.inverse()
        sims = []
        for lv, s in zip(self.levels, self.shots):
            view = View.create(lv.K, lv.width, lv.height, inv @ s.T_P_source)
            sims.append(lv.similarity(self.run.projector.render(view, step_mm=self.step).raw))
        return sims

    def __call__(self, x) -> float:
        self.run.tick()
        f = -float(np.mean(self.per_shot(x)))
        if f < self.best[0]:
            self.best = (f, np.array(x, dtype=np.float64))
        if self.stage is not None:
            self.run.report(self.stage, -self.best[0], self.best[1])
        return f


class _Run:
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


def optimise_level(run: _Run, cost: _Cost, level: XrayRegLevel, x0: np.ndarray,
                   rng: np.random.Generator, max_evals: int | None = None) -> np.ndarray:
    """The best parameters found at one level from ``x0`` (within the search box)."""
    cfg = run.cfg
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


def register_xray(volume: Volume, shots: Sequence[XrayShot], T_P_Pre_init: RigidTransform,
                  cfg: RegistrationXray = RegistrationXray(), *, threads: int = 2,
                  backend: str = "cpu", progress: Callable[[Progress], None] | None = None,
                  cancel: Callable[[], bool] | None = None,
                  clock: Callable[[], float] = time.monotonic) -> XrayRegistrationResult:
    """Register ``volume`` to the patient marker from ``shots`` starting at ``T_P_Pre_init``.

    Raises ``GeometryError`` for unusable shots (a field of view too small at a level, a
    blank image) and :class:`RegistrationCancelled`. A result that fails the trust checks
    is returned with ``accepted`` False and its reasons (never raised).
    """
    from engine.registration_xray.checks import trust_checks

    if not shots:
        raise GeometryError("no shots to register with")
    t0 = clock()
    centre = anatomy_centre(volume, cfg.bone_threshold_hu)
    pose = CentredPose(T_P_Pre_init, centre)
    budget = sum(lv.max_evals for lv in cfg.levels) + (cfg.check_evals * len(shots)
                                                      if len(shots) > 1 else 0)
    rng = np.random.default_rng(cfg.seed)
    with Projector(volume, backend=backend, threads=threads, mode="mono",
                   step_mm=cfg.levels[-1].step_mm, max_cached_layouts=2 * len(cfg.levels) + 2) as proj:
        run = _Run(proj, pose, cfg, budget, progress, cancel, clock)
        x = np.zeros(6)
        log = []
        for i, level in enumerate(cfg.levels):
            stage = f"level {i + 1}/{len(cfg.levels)}: {level.size_px} px, {level.optimiser}"
            cost = _Cost(run, _level_shots(shots, level), shots, level.step_mm, stage)
            x = optimise_level(run, cost, level, x, rng)
            log.append({"size_px": level.size_px, "evaluations": run.evals,
                        "similarity": -cost.best[0], "seconds": clock() - t0})
        final = cost
        sims = final.per_shot(x)
        run.report("checking the result", float(np.mean(sims)), x, force=True)
        reasons, disagreement = trust_checks(run, final, cfg.levels[-1], shots, x, sims, rng)
    T = pose.T_P_Pre(x)
    pts = target_points(centre)
    results = tuple(ShotResult(s.name, float(v), d) for s, v, d in zip(shots, sims, disagreement))
    return XrayRegistrationResult(T, T_P_Pre_init, float(np.mean(sims)), results, clock() - t0,
                                  run.evals, not reasons, tuple(reasons),
                                  target_error_mm(T, T_P_Pre_init, pts), centre, tuple(log))
