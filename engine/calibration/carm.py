"""C-arm source calibration: ``T_C_Source`` from X-rays of a tracked sphere phantom (paper 2.1.1).

Each shot n has the phantom's tracked pose ``T_S_Cali[n]``, the gantry marker's ``T_S_C[n]``
and an image in which :mod:`blobs` finds the sphere shadows. The tracked poses put every
sphere of every shot into the gantry frame C (``X_C = inv(T_S_C) · T_S_Cali · P_i``), so the
one unknown is ``T_C_Source`` (6 DoF), fitted jointly to all shots' shadows by least squares
(and ``K``'s f, cx, cy when ``refine_k``), with each shot's tracked pose free to move within
the tracker's noise (a bundle adjustment, :func:`carm_fit.joint_fit`: taking the tracked
poses as exact triples the error at 0.15 mm / 0.05 deg of tracker noise, see
``bench/calibration_bench.py``). Which shadow is which sphere is not given:

1. per shot, every assignment is tried with ``cv2.solvePnP`` (SQPnP, refined by
   Levenberg-Marquardt), each giving a candidate ``T_C_Source``;
2. the candidate that reprojects the most shots within ``consensus_mm`` wins; each shot's
   assignment is then the best of all N! under it, and a shot whose second-best assignment
   is nearly as good (``ambiguity_ratio``) is refused;
3. the chordal mean (:func:`engine.geometry.average_transforms`) of the per-shot solutions
   starts the joint fit; after it, assignments are re-scored, and the shot with the largest
   residual is dropped while it exceeds ``outlier_factor`` x the median and
   ``outlier_floor_px`` (never below ``min_shots``), refitting each time.

Errors are reported per shot in pixels and in mm at the isocentre (px x SID / f). The paper's
own method (per-shot PnP, then the mean) is reported alongside as ``per_shot_mean``.
Thread: a :class:`CArmCalibrator` belongs to one thread; results are immutable.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import permutations

import numpy as np

from engine.calibration import CalibrationError
from engine.calibration.blobs import BlobDetection, find_sphere_shadows
from engine.calibration.carm_fit import (assignment_costs, joint_fit, pnp_candidates,
                                         points_in_C, project_points)
from engine.geometry import RigidTransform, average_transforms, pose_distance, validate_intrinsics


@dataclass(frozen=True)
class CalibrationPhantom:
    """Sphere centres in the phantom marker's frame Cali (mm) and their diameter (mm)."""

    spheres_mm: np.ndarray
    diameter_mm: float

    def __post_init__(self):
        p = np.asarray(self.spheres_mm, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or not 4 <= len(p) <= 6 or not np.all(np.isfinite(p)):
            raise CalibrationError("phantom", f"spheres_mm must be 4 to 6 points [x, y, z], got shape {p.shape}")
        if not (np.isfinite(self.diameter_mm) and 1.0 <= self.diameter_mm <= 50.0):
            raise CalibrationError("phantom", f"sphere_diameter_mm must be 1..50, got {self.diameter_mm}")
        d = np.linalg.norm(p[:, None] - p[None], axis=2)[np.triu_indices(len(p), 1)]
        if d.min() < 1.5 * self.diameter_mm:
            raise CalibrationError("phantom", f"two spheres are {d.min():.1f} mm apart: closer than 1.5 diameters")
        p.setflags(write=False)
        object.__setattr__(self, "spheres_mm", p)
        object.__setattr__(self, "diameter_mm", float(self.diameter_mm))


@dataclass(frozen=True)
class CArmOptions:
    """Settings of the calibration (px: image pixels; mm at the isocentre where named)."""

    refine_k: bool = False
    min_shots: int = 3
    outlier_factor: float = 3.0
    outlier_floor_px: float = 1.0
    ambiguity_ratio: float = 2.0
    consensus_mm: float = 5.0
    depth_mm: tuple[float, float] = (150.0, 1100.0)   # source to phantom: the shadow size prior
    min_snr: float = 6.0
    # the bundle adjustment's error model (joint_fit): an optical tracker's class-typical
    # noise per marker (NDI Polaris: 0.25 mm RMS) and the shadow centres' precision;
    # tracker_noise_mm = tracker_noise_deg = 0 fits T_C_Source alone (tracked poses exact)
    tracker_noise_mm: float = 0.25
    tracker_noise_deg: float = 0.1
    image_sigma_px: float = 0.2


@dataclass(frozen=True, eq=False)
class ShotFit:
    """One shot: used or not (``reason``), residuals under the result (None when its shadows
    were not found), ``uv`` the shadows in sphere order, ``predicted_uv`` the spheres
    projected with the result."""

    name: str
    used: bool
    reason: str | None
    rms_px: float | None = None
    rms_mm_iso: float | None = None
    uv: np.ndarray | None = None
    predicted_uv: np.ndarray | None = None
    detection: BlobDetection | None = None

    def to_json(self) -> dict:
        out = {"name": self.name, "used": self.used,
               "rms_px": None if self.rms_px is None else round(self.rms_px, 4),
               "rms_mm_iso": None if self.rms_mm_iso is None else round(self.rms_mm_iso, 4)}
        if self.reason:
            out["reason"] = self.reason
        return out


@dataclass(frozen=True, eq=False)
class CArmCalibrationResult:
    """``T_C_Source`` (and ``K``, refined or as given), RMS over the used shots, 1-sigma
    uncertainties from the fit's Jacobian, every shot's fit, and the per-shot-mean result."""

    T_C_Source: RigidTransform
    K: np.ndarray
    k_refined: bool
    rms_px: float
    rms_mm_iso: float
    std_mm: float
    std_deg: float
    shots: tuple[ShotFit, ...]
    per_shot_mean: RigidTransform
    image_shape: tuple[int, int] = (0, 0)

    @property
    def n_used(self) -> int:
        return sum(s.used for s in self.shots)

    def to_json(self) -> dict:
        d_mm, d_deg = pose_distance(self.T_C_Source, self.per_shot_mean)
        return {"schema": "calibrate-carm/1", "T_C_Source": self.T_C_Source.to_list(),
                "K": np.asarray(self.K).tolist(), "k_refined": self.k_refined,
                "rms_px": round(self.rms_px, 4), "rms_mm_iso": round(self.rms_mm_iso, 4),
                "std_mm": round(self.std_mm, 4), "std_deg": round(self.std_deg, 5),
                "shots_used": self.n_used, "shots": [s.to_json() for s in self.shots],
                "per_shot_mean": {"T_C_Source": self.per_shot_mean.to_list(),
                                  "distance_mm": round(d_mm, 4), "angle_deg": round(d_deg, 5)}}


@dataclass
class _Shot:
    name: str
    T_S_Cali: RigidTransform
    T_S_C: RigidTransform
    detection: BlobDetection
    reason: str | None
    X_C: np.ndarray = field(default=None)


class CArmCalibrator:
    """Collects shots one at a time (:meth:`add_shot` finds the shadows at once, so a wizard
    can show them) and fits on demand (:meth:`solve`, any number of times)."""

    def __init__(self, phantom: CalibrationPhantom, K, *, options: CArmOptions = CArmOptions(),
                 source_to_isocenter_mm: float = 600.0, fov="auto"):
        self.phantom = phantom
        self.K = validate_intrinsics(K)
        self.options = options
        self.sid_mm = float(source_to_isocenter_mm)
        self.fov = fov
        self._shots: dict[str, _Shot] = {}
        self._shape: tuple[int, int] | None = None

    @property
    def names(self) -> list[str]:
        return list(self._shots)

    def radius_range_px(self) -> tuple[float, float]:
        r, f = self.phantom.diameter_mm / 2.0, float(self.K[0, 0])
        return f * r / self.options.depth_mm[1], f * r / self.options.depth_mm[0]

    def add_shot(self, name: str, image, T_S_Cali: RigidTransform, T_S_C: RigidTransform) -> ShotFit:
        """Find the sphere shadows of one shot; returns it unfitted (``reason`` set when its
        shadows cannot serve). A name already added is replaced."""
        img = np.asarray(image)
        if self._shape is not None and img.shape[:2] != self._shape:
            raise CalibrationError(name, f"image is {img.shape[1]}x{img.shape[0]}, the other shots "
                                         f"{self._shape[1]}x{self._shape[0]}")
        try:
            det = find_sphere_shadows(img, self.radius_range_px(), fov=self.fov, min_snr=self.options.min_snr)
        except ValueError as exc:
            raise CalibrationError(name, str(exc)) from None
        self._shape = img.shape[:2]
        shot = _Shot(name, T_S_Cali, T_S_C, det, _detection_problem(det, len(self.phantom.spheres_mm)))
        shot.X_C = points_in_C(T_S_C, T_S_Cali, self.phantom.spheres_mm)
        self._shots[name] = shot
        return ShotFit(name, False, shot.reason, detection=det)

    def remove_shot(self, name: str) -> None:
        self._shots.pop(name, None)

    def solve(self) -> CArmCalibrationResult:
        """Fit ``T_C_Source`` to the shots so far. Raises CalibrationError when fewer than
        ``min_shots`` shots can be used (the reasons of the others in the message)."""
        o = self.options
        shots = list(self._shots.values())
        good = [s for s in shots if s.reason is None]
        self._need(good, shots)
        perms = np.array(list(permutations(range(len(self.phantom.spheres_mm)))))
        start, per_shot = self._consensus(good, perms)
        reasons: dict[str, str] = {}
        T, K = start, self.K.copy()
        dropped: set[str] = set()
        while True:
            assign = {}
            for s in good:
                if s.name in dropped:
                    continue
                costs = assignment_costs(K, T, s.X_C, s.detection.uv, perms)
                order = np.argsort(costs)
                best, second = costs[order[0]], costs[order[1]]
                if second < max(o.ambiguity_ratio * best, best + 0.5):
                    reasons[s.name] = (f"ambiguous: two assignments of shadows to spheres fit "
                                       f"nearly as well ({best:.2f} px vs {second:.2f} px)")
                    dropped.add(s.name)
                    continue
                assign[s.name] = perms[order[0]]
            used = [s for s in good if s.name not in dropped]
            self._need(used, shots, reasons)
            fit = joint_fit(T, K, [s.T_S_C.inverse() @ s.T_S_Cali for s in used], self.phantom.spheres_mm,
                            [s.detection.uv[assign[s.name]] for s in used], o.refine_k,
                            sigma_px=o.image_sigma_px, tracker_mm=o.tracker_noise_mm,
                            tracker_deg=o.tracker_noise_deg)
            T, K = fit.T, fit.K
            rms = {s.name: r for s, r in zip(used, fit.shot_rms)}
            med = float(np.median(list(rms.values())))
            worst = max(rms, key=rms.get)
            if len(used) > o.min_shots and rms[worst] > o.outlier_factor * med and rms[worst] > o.outlier_floor_px:
                reasons[worst] = (f"dropped: residual {rms[worst]:.2f} px, more than {o.outlier_factor:g} x "
                                  f"the median {med:.2f} px of the fit that still included it")
                dropped.add(worst)
                continue
            break
        mean = average_transforms([per_shot[s.name] for s in used if s.name in per_shot] or [T])
        return self._result(T, K, fit, shots, {s.name for s in used}, reasons, perms, mean)

    # -- steps --------------------------------------------------------------------------
    def _need(self, usable, shots, reasons=None) -> None:
        n = self.options.min_shots
        if len(usable) >= n:
            return
        why = [f"{s.name}: {(reasons or {}).get(s.name) or s.reason}" for s in shots
               if s not in usable and ((reasons or {}).get(s.name) or s.reason)]
        tail = f" (refused: {'; '.join(why)})" if why else ""
        raise CalibrationError("calibrate-carm", f"{len(usable)} usable shot(s), at least {n} needed{tail}")

    def _consensus(self, good, perms):
        """The start: the PnP candidate agreeing with most shots, then the chordal mean of
        each shot's own PnP under that candidate's assignment. Also returns those per-shot
        ``T_C_Source`` (the paper's estimates, for the per-shot mean)."""
        K = self.K
        cands = []
        for s in good:
            for T_src_cali, _ in pnp_candidates(self.phantom.spheres_mm, s.detection.uv, K, perms, keep=2):
                cands.append(s.T_S_C.inverse() @ s.T_S_Cali @ T_src_cali.inverse())
        tol_px = self.options.consensus_mm * K[0, 0] / self.sid_mm
        best, best_score = None, None
        for c in cands:
            r = np.array([assignment_costs(K, c, s.X_C, s.detection.uv, perms).min() for s in good])
            score = (int((r < tol_px).sum()), -float(np.minimum(r, tol_px).sum()))
            if best_score is None or score > best_score:
                best, best_score = c, score
        per_shot = {}
        for s in good:
            costs = assignment_costs(K, best, s.X_C, s.detection.uv, perms)
            if costs.min() >= tol_px:
                continue
            p = perms[int(np.argmin(costs))]
            T_src_cali = pnp_candidates(self.phantom.spheres_mm, s.detection.uv[p], K, perms[:1], keep=1)[0][0]
            per_shot[s.name] = s.T_S_C.inverse() @ s.T_S_Cali @ T_src_cali.inverse()
        start = average_transforms(list(per_shot.values())) if per_shot else best
        return start, per_shot

    def _result(self, T, K, fit, shots, used, reasons, perms, mean) -> CArmCalibrationResult:
        mm_per_px = self.sid_mm / float(K[0, 0])
        fits = []
        for s in shots:
            if s.reason is not None:
                fits.append(ShotFit(s.name, False, s.reason, detection=s.detection))
                continue
            pred = project_points(K, T, s.X_C)
            costs = assignment_costs(K, T, s.X_C, s.detection.uv, perms)
            uv = s.detection.uv[perms[int(np.argmin(costs))]]
            r = float(np.sqrt(np.mean(np.sum((pred - uv) ** 2, axis=1))))
            fits.append(ShotFit(s.name, s.name in used, None if s.name in used else reasons.get(s.name),
                                r, r * mm_per_px, uv, pred, s.detection))
        return CArmCalibrationResult(T, K, self.options.refine_k, fit.rms_px, fit.rms_px * mm_per_px,
                                     fit.std_mm, fit.std_deg, tuple(fits), mean, self._shape or (0, 0))


def _detection_problem(det: BlobDetection, n: int) -> str | None:
    """Why a shot's shadows cannot serve (None when exactly ``n`` complete ones were found)."""
    k = len(det.blobs)
    if k == n and not det.cut:
        return None
    if det.cut:
        where = ", ".join(f"({u:.0f}, {v:.0f})" for u, v in det.cut)
        return (f"{k} complete sphere shadows, {n} needed: a shadow is cut by the edge of the field "
                f"of view at {where}")
    if k < n:
        extra = f" ({det.rejected[0]})" if det.rejected else " (a sphere outside the field of view?)"
        return f"{k} sphere shadows found, {n} needed{extra}"
    return f"{k} sphere-like shadows found, {n} expected: something else in the beam looks like a sphere"
