"""Cannula pivot and spin calibration, and the divot check (paper sec. 2.1.2; SlicerIGT style).

- **Pivot**: the tip rests in a divot while the tool is tilted around it. Every tracked pose
  ``T_S_T = (R_i, t_i)`` maps the tip (tool frame T) to the same pivot point (tracker frame S):
  ``[R_i | -I] [tip; pivot] = -t_i``, solved by linear least squares. Poses whose residual
  exceeds ``outlier_factor`` x the median are dropped and the fit repeated (their count is
  reported). Refused: fewer than ``MIN_POSES`` poses, an orientation spread below
  ``min_spread_deg`` (SlicerIGT's default 15 deg; the spread is the largest angle between two
  poses), or rotation about one axis only (the tip along that axis is then undetermined).
- **Spin**: the tool turns about its own shaft (tip still in the divot). The relative
  rotations of the poses share one axis: ``n_tool`` (tool frame) is the null vector of the
  stacked ``R_j^T R_i - I``. It is oriented from the tip toward where it drills, i.e. away from
  the marker (``n_tool · tip > 0``), so the pivot and spin steps may come in either order.
  The RMS wobble of the shaft direction in S is the spin's residual.
- **Check**: the calibrated tip touching a divot at a known position (tracker frame, or a
  reference marker's frame when its poses are given): the error is independent of the pivot
  RMS, which a tool that slips in its divot or a bent shaft can keep low.

Units: mm, degrees. Pure functions plus :class:`PivotCalibrator` for a wizard; any thread.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.calibration import CalibrationError
from engine.geometry import GeometryError, RigidTransform, rotation_angles_deg

MIN_POSES = 10
MIN_SPREAD_DEG = 15.0            # SlicerIGT's MinimumOrientationDifferenceDeg
ONE_AXIS_RATIO = 0.1             # second / first singular value of the rotation axes below this


def _stack(poses, what: str) -> tuple[np.ndarray, np.ndarray]:
    """(R (n, 3, 3), t (n, 3)) of a list of RigidTransforms or 4x4 arrays."""
    mats = [p.matrix if isinstance(p, RigidTransform) else np.asarray(p, dtype=np.float64) for p in poses]
    try:
        M = np.stack(mats) if mats else np.zeros((0, 4, 4))
    except ValueError:
        raise CalibrationError(what, "poses must all be 4x4 matrices") from None
    if M.ndim != 3 or M.shape[1:] != (4, 4):
        raise CalibrationError(what, f"poses must be 4x4 matrices, got shape {M.shape[1:]}")
    return M[:, :3, :3], M[:, :3, 3]


def rotation_spread_deg(R: np.ndarray) -> float:
    """Largest rotation angle between any two of the stacked rotations (n, 3, 3)."""
    if len(R) < 2:
        return 0.0
    return float(max(rotation_angles_deg(R[i], R[i + 1:]).max() for i in range(len(R) - 1)))


def _enough(poses, what: str, min_poses: int, min_spread_deg: float, problem: str, advice: str):
    """(R, t, spread) of ``poses``, or CalibrationError when too few or too little rotation."""
    R, t = _stack(poses, what)
    if len(R) < min_poses:
        raise CalibrationError(what, f"{len(R)} poses, at least {min_poses} needed")
    spread = rotation_spread_deg(R)
    if spread < min_spread_deg:
        raise CalibrationError(what, f"{problem} {spread:.1f} deg, at least {min_spread_deg:g} deg "
                                     f"needed ({advice})")
    return R, t, spread


def _axis_ratio(R: np.ndarray) -> float:
    """How far the relative rotations are from sharing one axis: the second over the first
    singular value of their angle-weighted axes (0: one axis only)."""
    from scipy.spatial.transform import Rotation

    rel = np.einsum("ji,njk->nik", R[0], R[1:])                       # R_0^T R_i
    rv = Rotation.from_matrix(rel).as_rotvec()
    s = np.linalg.svd(rv, compute_uv=False)
    return float(s[1] / s[0]) if s[0] > 0 else 0.0


@dataclass(frozen=True, eq=False)
class PivotResult:
    """Tip (tool frame), pivot point (tracker frame), RMS of the poses used, every pose's
    residual (mm), which were used, and the orientation spread (deg)."""

    tip_mm: np.ndarray
    pivot_mm: np.ndarray
    rms_mm: float
    residuals_mm: np.ndarray
    used: np.ndarray
    spread_deg: float

    @property
    def n_dropped(self) -> int:
        return int((~self.used).sum())


def pivot_calibration(poses, *, min_spread_deg: float = MIN_SPREAD_DEG, outlier_factor: float = 3.0,
                      min_poses: int = MIN_POSES) -> PivotResult:
    """Tip and pivot point from tracked tool poses ``T_S_T`` (see the module docstring)."""
    R, t, spread = _enough(poses, "pivot", min_poses, min_spread_deg,
                           "the tool did not rotate enough: orientation spread",
                           "tilt it further around the divot")
    n = len(R)
    ratio = _axis_ratio(R)
    if ratio < ONE_AXIS_RATIO:
        raise CalibrationError("pivot", f"the tool rotated about one axis only (axis spread ratio "
                                        f"{ratio:.3f} < {ONE_AXIS_RATIO}): the tip along that axis "
                                        f"is undetermined; tilt it in two directions")
    A = np.concatenate([R, np.broadcast_to(-np.eye(3), (n, 3, 3))], axis=2).reshape(3 * n, 6)
    used = np.ones(n, bool)
    for _ in range(20):
        rows = np.repeat(used, 3)
        x = np.linalg.lstsq(A[rows], -t.reshape(-1)[rows], rcond=None)[0]
        res = np.linalg.norm(np.einsum("nij,j->ni", R, x[:3]) + t - x[3:], axis=1)
        keep = res <= max(outlier_factor * float(np.median(res[used])), 1e-6)
        if keep.sum() < min_poses:
            raise CalibrationError("pivot", f"only {int(keep.sum())} of {n} poses agree on a pivot "
                                            f"point (at least {min_poses} needed): did the tip slip?")
        if np.array_equal(keep, used):
            break
        used = keep
    rms = float(np.sqrt(np.mean(res[used] ** 2)))
    return PivotResult(x[:3].copy(), x[3:].copy(), rms, res, used, spread)


@dataclass(frozen=True, eq=False)
class SpinResult:
    """The shaft axis ``n_tool`` (tool frame, unit; oriented when a tip was given), the RMS
    wobble of the shaft direction (deg), the spin's angle spread (deg) and, with a tip, the
    RMS motion of the tip during the spin (mm; 0 when the tip lies on the spin axis)."""

    n_tool: np.ndarray
    oriented: bool
    rms_deg: float
    spread_deg: float
    tip_motion_mm: float | None


def spin_calibration(poses, tip_mm=None, *, min_spread_deg: float = MIN_SPREAD_DEG,
                     min_poses: int = MIN_POSES) -> SpinResult:
    """``n_tool`` from poses turning about the shaft; oriented by ``tip_mm`` when given."""
    R, t, spread = _enough(poses, "spin", min_poses, min_spread_deg,
                           "the tool did not turn enough about its shaft: spread",
                           "turn it further, tip in the divot")
    n = len(R)
    i, j = np.triu_indices(n, 1)
    M = np.einsum("nki,nkj->nij", R[j], R[i]) - np.eye(3)               # R_j^T R_i - I
    axis = np.linalg.svd(M.reshape(-1, 3))[2][-1]
    shaft_S = np.einsum("nij,j->ni", R, axis)                           # the shaft in S, per pose
    mean = shaft_S.mean(axis=0)
    mean /= np.linalg.norm(mean)
    wobble = np.degrees(np.arccos(np.clip(shaft_S @ mean, -1.0, 1.0)))
    motion = None
    oriented = tip_mm is not None
    if oriented:
        tip = np.asarray(tip_mm, dtype=np.float64)
        along = float(axis @ tip)
        if abs(along) < 1e-3 * max(1.0, float(np.linalg.norm(tip))):
            raise CalibrationError("spin", "the tip lies level with the marker's origin along the "
                                           "shaft: cannot tell which way the tool drills")
        axis = axis if along > 0 else -axis
        p = np.einsum("nij,j->ni", R, tip) + t
        motion = float(np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=1))))
    return SpinResult(axis, oriented, float(np.sqrt(np.mean(wobble ** 2))), spread, motion)


@dataclass(frozen=True, eq=False)
class CheckResult:
    """Tip touching a known divot: ``error_mm`` = distance of the mean tip from the divot (the
    calibration's error), ``spread_mm`` = RMS of the samples about their mean (noise),
    ``max_mm`` the largest single distance; ``frame`` "S" or "reference"."""

    error_mm: float
    spread_mm: float
    max_mm: float
    n: int
    frame: str


def divot_check(poses, tip_mm, divot_mm, T_S_Ref=None) -> CheckResult:
    """The tip at each tool pose vs ``divot_mm`` (in S, or in the reference marker frame when
    ``T_S_Ref`` gives one pose per tool pose, or one for all)."""
    R, t = _stack(poses, "check")
    if len(R) == 0:
        raise CalibrationError("check", "no poses")
    tip_S = np.einsum("nij,j->ni", R, np.asarray(tip_mm, dtype=np.float64)) + t
    divot = np.asarray(divot_mm, dtype=np.float64).reshape(3)
    if T_S_Ref is None:
        d_S, frame = np.broadcast_to(divot, tip_S.shape), "S"
    else:
        Rr, tr = _stack(T_S_Ref if isinstance(T_S_Ref, (list, tuple)) else [T_S_Ref], "check")
        if len(Rr) not in (1, len(R)):
            raise CalibrationError("check", f"{len(Rr)} reference poses for {len(R)} tool poses")
        d_S, frame = np.einsum("nij,j->ni", Rr, divot) + tr, "reference"
    diff = tip_S - d_S
    mean = diff.mean(axis=0)
    dist = np.linalg.norm(diff, axis=1)
    return CheckResult(float(np.linalg.norm(mean)),
                       float(np.sqrt(np.mean(np.sum((diff - mean) ** 2, axis=1)))),
                       float(dist.max()), len(R), frame)


def poses_from_json(value, what: str) -> list[RigidTransform]:
    """A JSON list of 4x4 matrices as validated transforms (CalibrationError naming ``what``)."""
    if not isinstance(value, list):
        raise CalibrationError(what, "must be a list of 4x4 matrices")
    out = []
    for k, m in enumerate(value):
        try:
            out.append(RigidTransform.from_matrix(m, what=f"{what}[{k}]", tol=1e-4))
        except GeometryError as exc:
            raise CalibrationError(what, str(exc)) from None
    return out


class PivotCalibrator:
    """Poses collected one at a time (a wizard fed by the tracker), results on demand.

    ``progress()`` is cheap enough to call per frame (counts and spreads); ``pivot()``,
    ``spin()`` and ``check()`` raise CalibrationError (with what is missing) until their data
    suffice. The spin axis is oriented by the pivot tip once both exist, in either order.
    """

    def __init__(self, *, min_spread_deg: float = MIN_SPREAD_DEG, outlier_factor: float = 3.0):
        self.min_spread_deg, self.outlier_factor = float(min_spread_deg), float(outlier_factor)
        self.pivot_poses: list[RigidTransform] = []
        self.spin_poses: list[RigidTransform] = []
        self.check_poses: list[tuple[RigidTransform, RigidTransform | None]] = []

    def add_pivot_pose(self, T_S_T: RigidTransform) -> None:
        self.pivot_poses.append(T_S_T)

    def add_spin_pose(self, T_S_T: RigidTransform) -> None:
        self.spin_poses.append(T_S_T)

    def add_check_pose(self, T_S_T: RigidTransform, T_S_Ref: RigidTransform | None = None) -> None:
        self.check_poses.append((T_S_T, T_S_Ref))

    def progress(self) -> dict:
        """``{"pivot_poses", "pivot_spread_deg", "spin_poses", "spin_spread_deg", "needed_deg"}``."""
        def spread(ps):
            return rotation_spread_deg(_stack(ps, "poses")[0]) if len(ps) > 1 else 0.0
        return {"pivot_poses": len(self.pivot_poses), "pivot_spread_deg": spread(self.pivot_poses),
                "spin_poses": len(self.spin_poses), "spin_spread_deg": spread(self.spin_poses),
                "needed_deg": self.min_spread_deg}

    def pivot(self) -> PivotResult:
        return pivot_calibration(self.pivot_poses, min_spread_deg=self.min_spread_deg,
                                 outlier_factor=self.outlier_factor)

    def spin(self) -> SpinResult:
        tip = self.pivot().tip_mm if self.pivot_poses else None
        return spin_calibration(self.spin_poses, tip, min_spread_deg=self.min_spread_deg)

    def check(self, divot_mm, tip_mm=None) -> CheckResult:
        """The divot check with ``tip_mm`` (default: this calibrator's pivot tip). Reference
        poses: all given or none."""
        refs = [r for _, r in self.check_poses]
        if any(r is None for r in refs) and not all(r is None for r in refs):
            raise CalibrationError("check", "reference poses given for some samples only")
        tip = self.pivot().tip_mm if tip_mm is None else tip_mm
        return divot_check([T for T, _ in self.check_poses], tip, divot_mm,
                           None if refs and refs[0] is None else (refs or None))
