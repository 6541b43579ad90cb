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

from engine.config import RegistrationXray
from engine.ct.volume import Volume
from engine.drr.projector import Projector
from engine.geometry import GeometryError, RigidTransform
from engine.registration_xray.checks import trust_checks
from engine.registration_xray.pose import CentredPose, anatomy_centre, target_error_mm, target_points
from engine.registration_xray.search import Cost, Progress, Search, level_shots, optimise_level
from engine.registration_xray.shots import XrayShot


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
        search = Search(proj, pose, cfg, budget, progress, cancel, clock)
        x = np.zeros(6)
        log = []
        for i, level in enumerate(cfg.levels):
            stage = f"level {i + 1}/{len(cfg.levels)}: {level.size_px} px, {level.optimiser}"
            cost = Cost(search, level_shots(shots, level), shots, level.step_mm, stage)
            x = optimise_level(search, cost, level, x, rng)
            log.append({"size_px": level.size_px, "evaluations": search.evals,
                        "similarity": -cost.best[0], "seconds": clock() - t0})
        final = cost
        sims = final.per_shot(x)
        search.report("checking the result", float(np.mean(sims)), x, force=True)
        reasons, disagreement = trust_checks(search, final, cfg.levels[-1], shots, x, sims, rng)
    T = pose.T_P_Pre(x)
    pts = target_points(centre)
    results = tuple(ShotResult(s.name, float(v), d) for s, v, d in zip(shots, sims, disagreement))
    return XrayRegistrationResult(T, T_P_Pre_init, float(np.mean(sims)), results, clock() - t0,
                                  search.evals, not reasons, tuple(reasons),
                                  target_error_mm(T, T_P_Pre_init, pts), centre, tuple(log))
