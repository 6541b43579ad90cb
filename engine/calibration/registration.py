"""CT-to-patient registration ``T_P_Pre``: from the reference frame's spheres in the CT, or from
fiducials touched with the calibrated tip (paper sec. 2.1.3; DESIGN.md "register-markers").

- :func:`fit_rigid`: Horn / Umeyama least-squares rigid fit (SVD, reflection excluded).
- :func:`register_markers`: spheres found in the CT (:mod:`ct_spheres`), matched to the
  marker geometry (MARKER.json, frame P) without a given order: every injective assignment of
  at least 3 found spheres to marker spheres whose pairwise distances agree within
  ``distance_tol_mm`` is fitted; the lowest FRE wins (more matched spheres first); refused
  when a different assignment fits nearly as well (a symmetric geometry, two frames).
- :func:`register_points`: paired points (CT fiducials, e.g. from a Slicer ``.mrk.json``
  via :mod:`markups`, and the same points touched in P), FRE per point, refusing fewer than 3
  or collinear points and warning for a nearly collinear configuration.

FRE = RMS of the fitted points' residuals (mm). ``T_P_Pre`` maps CT (LPS mm) to P. Any thread.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations, permutations

import numpy as np

from engine.calibration import CalibrationError
from engine.geometry import RigidTransform

COLLINEAR_REFUSE = 0.02      # second / first singular value of the centred points
COLLINEAR_WARN = 0.15


def fit_rigid(src, dst) -> RigidTransform:
    """The rigid ``T`` minimising sum |T src_i - dst_i|^2 (Horn/Umeyama, det fixed to +1)."""
    a, b = np.asarray(src, dtype=np.float64), np.asarray(dst, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3 or len(a) < 3:
        raise CalibrationError("registration", f"need >= 3 paired 3D points, got {a.shape} and {b.shape}")
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    R = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return RigidTransform.from_rt(R, cb - R @ ca)


def collinearity(points) -> float:
    """Second over first singular value of the centred points: 0 for points on a line."""
    p = np.asarray(points, dtype=np.float64)
    s = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    return float(s[1] / s[0]) if s[0] > 0 else 0.0


@dataclass(frozen=True, eq=False)
class Registration:
    """``T_P_Pre``, FRE (mm), and per fitted point: CT position, partner index, residual."""

    T_P_Pre: RigidTransform
    fre_mm: float
    ct_mm: np.ndarray
    partner: tuple[int, ...]
    residuals_mm: np.ndarray
    method: str
    warnings: tuple[str, ...] = ()
    names: tuple[str, ...] = ()
    rejected: tuple[str, ...] = field(default=())

    def to_json(self) -> dict:
        key = "spheres" if self.method == "markers" else "points"
        rows = []
        for i, (c, j, r) in enumerate(zip(self.ct_mm, self.partner, self.residuals_mm)):
            row = {"ct_mm": [round(float(v), 4) for v in c],
                   ("marker_index" if key == "spheres" else "index"): int(j),
                   "residual_mm": round(float(r), 4)}
            if self.names:
                row["name"] = self.names[i]
            rows.append(row)
        return {"schema": "register/1", "method": self.method, "T_P_Pre": self.T_P_Pre.to_list(),
                "fre_mm": round(self.fre_mm, 4), key: rows, "warnings": list(self.warnings)}


def _fit(ct, p) -> tuple[RigidTransform, np.ndarray]:
    T = fit_rigid(ct, p)
    return T, np.linalg.norm(T @ np.asarray(ct) - np.asarray(p), axis=1)


def register_points(ct_points, patient_points, names=()) -> Registration:
    """Paired-point registration: ``ct_points[i]`` (LPS) is ``patient_points[i]`` (frame P)."""
    ct, p = np.asarray(ct_points, dtype=np.float64), np.asarray(patient_points, dtype=np.float64)
    if ct.ndim != 2 or ct.shape[1:] != (3,) or ct.shape != p.shape:
        raise CalibrationError("fiducials", f"need paired 3D points, got {ct.shape} and {p.shape}")
    if len(ct) < 3:
        raise CalibrationError("fiducials", f"{len(ct)} fiducial pair(s), at least 3 needed")
    lin = min(collinearity(ct), collinearity(p))
    if lin < COLLINEAR_REFUSE:
        raise CalibrationError("fiducials", f"the fiducials lie on a line (spread ratio {lin:.3f}): "
                                            f"the rotation about it is undetermined; add one off the line")
    warnings = []
    if lin < COLLINEAR_WARN:
        warnings.append(f"fiducials nearly collinear (spread ratio {lin:.2f} < {COLLINEAR_WARN}): "
                        f"targets away from their line will be less accurate")
    T, res = _fit(ct, p)
    return Registration(T, float(np.sqrt(np.mean(res ** 2))), ct, tuple(range(len(ct))), res,
                        "points", tuple(warnings), tuple(names))


def touched_point(T_S_T: RigidTransform, T_S_P: RigidTransform, tip_mm) -> np.ndarray:
    """Where the calibrated tip is, in the patient-marker frame: ``inv(T_S_P) · T_S_T · tip``."""
    return (T_S_P.inverse() @ T_S_T) @ np.asarray(tip_mm, dtype=np.float64)


def _pairwise(p) -> np.ndarray:
    return np.linalg.norm(p[:, None] - p[None], axis=2)


def marker_symmetries(marker_mm, tol_mm: float = 1.0) -> list[tuple[int, ...]]:
    """Non-identity permutations mapping the marker onto itself rigidly within ``tol_mm``."""
    m = np.asarray(marker_mm, dtype=np.float64)
    out = []
    for perm in permutations(range(len(m))):
        if perm == tuple(range(len(m))):
            continue
        if np.abs(_pairwise(m[list(perm)]) - _pairwise(m)).max() < tol_mm:
            _, res = _fit(m[list(perm)], m)
            if res.max() < tol_mm:
                out.append(perm)
    return out


def match_marker(ct_mm, marker_mm, *, distance_tol_mm: float = 2.0, ambiguity_ratio: float = 2.0):
    """Best assignment of found spheres ``ct_mm`` to ``marker_mm``: (ct indices, marker
    indices, transform, residuals). Raises CalibrationError (too few, none fits, ambiguous)."""
    ct, m = np.asarray(ct_mm, dtype=np.float64).reshape(-1, 3), np.asarray(marker_mm, dtype=np.float64)
    if len(ct) < 3:
        raise CalibrationError("register-markers", f"{len(ct)} sphere(s) of the frame found in the CT, "
                                                   "at least 3 needed")
    dc, dm = _pairwise(ct), _pairwise(m)
    for k in range(min(len(ct), len(m)), 2, -1):
        fits = []
        for cs in permutations(range(len(ct)), k):          # each mapping cs[i] -> ms[i] once
            for ms in combinations(range(len(m)), k):
                if np.abs(dc[np.ix_(cs, cs)] - dm[np.ix_(ms, ms)]).max() > distance_tol_mm:
                    continue
                T, res = _fit(ct[list(cs)], m[list(ms)])
                fits.append((float(np.sqrt(np.mean(res ** 2))), cs, ms, T, res))
        if not fits:
            continue
        fits.sort(key=lambda f: f[0])
        best = fits[0]
        rival = fits[1] if len(fits) > 1 else None
        if rival is not None and rival[0] < max(ambiguity_ratio * best[0], best[0] + 0.5):
            raise CalibrationError("register-markers", f"ambiguous: two matchings of the spheres to the "
                                                       f"marker fit nearly as well (FRE {best[0]:.2f} vs "
                                                       f"{rival[0]:.2f} mm): a symmetric geometry or two frames?")
        return list(best[1]), list(best[2]), best[3], best[4]
    raise CalibrationError("register-markers", f"{len(ct)} sphere(s) found, but no 3 of them have the "
                                               f"marker's distances (within {distance_tol_mm:g} mm)")


def register_markers(volume, marker: dict, *, threshold_hu: float = 1000.0,
                     distance_tol_mm: float = 2.0) -> Registration:
    """``T_P_Pre`` from the reference frame's spheres in ``volume`` (engine.ct.Volume).
    ``marker``: MARKER.json's dict, ``{"spheres_mm": [[x, y, z], ...] (P), "sphere_diameter_mm": d}``."""
    from engine.calibration.ct_spheres import find_spheres

    m, d = parse_marker(marker)
    found = find_spheres(volume, d, threshold_hu=threshold_hu)
    centres = np.array([s.centre_mm for s in found.spheres]).reshape(-1, 3)
    try:
        ci, mi, T, res = match_marker(centres, m, distance_tol_mm=distance_tol_mm)
    except CalibrationError as exc:
        why = f"; not the frame's: {'; '.join(found.rejected[:3])}" if found.rejected else ""
        raise CalibrationError(exc.what, exc.reason + why) from None
    warnings = []
    if len(mi) < len(m):
        warnings.append(f"{len(mi)} of the marker's {len(m)} spheres found in the CT")
    if len(ci) < len(centres):
        warnings.append(f"{len(centres) - len(ci)} other sphere(s) of {d:g} mm in the CT ignored")
    return Registration(T, float(np.sqrt(np.mean(res ** 2))), centres[ci], tuple(mi), res,
                        "markers", tuple(warnings), rejected=tuple(found.rejected))


def parse_marker(marker) -> tuple[np.ndarray, float]:
    """(spheres (N, 3) in P, diameter mm) of a MARKER.json dict; refuses bad or symmetric ones."""
    if not isinstance(marker, dict) or "spheres_mm" not in marker or "sphere_diameter_mm" not in marker:
        raise CalibrationError("marker", 'must be {"spheres_mm": [[x, y, z], ...], "sphere_diameter_mm": d}')
    try:
        m = np.asarray(marker["spheres_mm"], dtype=np.float64)
        d = float(marker["sphere_diameter_mm"])
    except (TypeError, ValueError):
        raise CalibrationError("marker", "spheres_mm and sphere_diameter_mm must be numbers") from None
    if m.ndim != 2 or m.shape[1] != 3 or not 3 <= len(m) <= 8 or not np.all(np.isfinite(m)):
        raise CalibrationError("marker", f"spheres_mm must be 3 to 8 points [x, y, z], got shape {m.shape}")
    if not (np.isfinite(d) and 2.0 <= d <= 40.0):
        raise CalibrationError("marker", f"sphere_diameter_mm must be 2..40, got {d:g}")
    if collinearity(m) < COLLINEAR_REFUSE:
        raise CalibrationError("marker", "the spheres lie on a line: no rotation can be found")
    sym = marker_symmetries(m)
    if sym:
        raise CalibrationError("marker", f"the geometry is symmetric (spheres {sym[0]} map onto it): "
                                         "their order could not be told apart in the CT")
    return m, d


class FiducialRegistration:
    """Paired-point registration fed one touch at a time (a wizard): the CT fiducials are
    known up front (picked, or :func:`markups.read_fiducials`); each :meth:`touch` records
    where the calibrated tip is, in P. :meth:`result` refits with every touch so far."""

    def __init__(self, names, ct_points):
        self.names = [str(n) for n in names]
        self.ct = np.asarray(ct_points, dtype=np.float64).reshape(len(self.names), 3)
        self.touched: dict[str, np.ndarray] = {}

    @property
    def remaining(self) -> list[str]:
        return [n for n in self.names if n not in self.touched]

    def touch(self, name: str, T_S_T: RigidTransform, T_S_P: RigidTransform, tip_mm) -> None:
        if name not in self.names:
            raise CalibrationError("fiducials", f"no CT fiducial named {name!r}")
        self.touched[name] = touched_point(T_S_T, T_S_P, tip_mm)

    def result(self) -> Registration:
        names = [n for n in self.names if n in self.touched]
        ct = self.ct[[self.names.index(n) for n in names]]
        return register_points(ct, np.array([self.touched[n] for n in names]).reshape(-1, 3), names)
