"""Rigid transforms, pinhole projection and rotation averaging.

Conventions (DESIGN.md, "Frames and the kinematic chain"):
- ``T_a_b`` maps points in frame ``b`` to frame ``a``; compose with ``@``:
  ``T_a_c = T_a_b @ T_b_c``.
- Lengths are millimetres; angles in the API are degrees unless a name says ``_rad``.
- Pixels are ``(u, v) = (column, row)``, the centre of the top-left pixel at (0, 0).

Pure numpy; safe to call from any thread.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

RIGID_TOL = 1e-6


class GeometryError(ValueError):
    """A matrix or view that is not what the geometry requires (not rigid, NaN, ...)."""


def _as_matrix(m, shape: tuple[int, ...], what: str) -> np.ndarray:
    try:
        a = np.asarray(m, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{what}: not numeric ({exc})") from None
    if a.shape != shape:
        raise GeometryError(f"{what}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise GeometryError(f"{what}: contains NaN or infinity")
    return a


def rigidity_error(m: np.ndarray) -> float:
    """Largest deviation of a 4x4 from a proper rigid transform (0 for a perfect one)."""
    m = np.asarray(m, dtype=np.float64)
    r = m[:3, :3]
    ortho = np.abs(r.T @ r - np.eye(3)).max()
    det = abs(np.linalg.det(r) - 1.0)
    bottom = np.abs(m[3] - np.array([0.0, 0.0, 0.0, 1.0])).max()
    return float(max(ortho, det, bottom))


@dataclass(frozen=True, eq=False)
class RigidTransform:
    """A proper rigid transform (rotation + translation in mm), immutable.

    Build with :meth:`from_matrix` (validated) or :meth:`from_rt`; ``a @ b`` composes,
    ``a @ points`` maps an (..., 3) array of points.
    """

    matrix: np.ndarray

    def __post_init__(self):
        m = np.array(self.matrix, dtype=np.float64)
        m.setflags(write=False)
        object.__setattr__(self, "matrix", m)

    # -- construction -------------------------------------------------------------
    @classmethod
    def identity(cls) -> "RigidTransform":
        return cls(np.eye(4))

    @classmethod
    def from_matrix(cls, m, what: str = "transform", tol: float = RIGID_TOL) -> "RigidTransform":
        """Validate a 4x4 (finite, rotation orthonormal with det +1, bottom row 0 0 0 1)."""
        a = _as_matrix(m, (4, 4), what)
        err = rigidity_error(a)
        if err > tol:
            raise GeometryError(f"{what}: not a rigid transform (deviation {err:.2e} > {tol:.0e})")
        return cls(a)

    @classmethod
    def from_rt(cls, r, t) -> "RigidTransform":
        m = np.eye(4)
        m[:3, :3] = _as_matrix(r, (3, 3), "rotation")
        m[:3, 3] = _as_matrix(t, (3,), "translation")
        return cls.from_matrix(m)

    @classmethod
    def from_translation(cls, t) -> "RigidTransform":
        return cls.from_rt(np.eye(3), t)

    @classmethod
    def from_axis_angle(cls, axis, angle_deg: float, t=(0.0, 0.0, 0.0)) -> "RigidTransform":
        return cls.from_rt(rotation_about(axis, angle_deg), t)

    # -- access --------------------------------------------------------------------
    @property
    def R(self) -> np.ndarray:
        return self.matrix[:3, :3]

    @property
    def t(self) -> np.ndarray:
        return self.matrix[:3, 3]

    def to_list(self) -> list[list[float]]:
        return self.matrix.tolist()

    # -- algebra -------------------------------------------------------------------
    def inverse(self) -> "RigidTransform":
        m = np.eye(4)
        rt = self.R.T
        m[:3, :3] = rt
        m[:3, 3] = -rt @ self.t
        return RigidTransform(m)

    def __matmul__(self, other):
        if isinstance(other, RigidTransform):
            return RigidTransform(self.matrix @ other.matrix)
        pts = np.asarray(other, dtype=np.float64)
        if pts.shape[-1] != 3:
            raise GeometryError(f"points must have shape (..., 3), got {pts.shape}")
        return pts @ self.R.T + self.t

    def apply_vector(self, v) -> np.ndarray:
        """Rotate direction vectors (no translation)."""
        return np.asarray(v, dtype=np.float64) @ self.R.T

    def __repr__(self) -> str:
        return f"RigidTransform(t={np.round(self.t, 3).tolist()})"


def rotation_about(axis, angle_deg: float) -> np.ndarray:
    """Rotation matrix for a right-handed rotation of ``angle_deg`` about ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    n = np.linalg.norm(a)
    if not np.isfinite(n) or n == 0:
        raise GeometryError("rotation axis must be a finite non-zero vector")
    a = a / n
    th = np.deg2rad(angle_deg)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(th) * k + (1 - np.cos(th)) * (k @ k)


def rotation_between(a, b) -> np.ndarray:
    """The smallest rotation taking direction ``a`` to direction ``b`` (for opposite ones: a
    half turn about an axis perpendicular to ``a``)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return rotation_about(perp, 180.0)
    return rotation_about(axis, float(np.degrees(np.arctan2(s, c))))


def look_at(eye, target, up_hint) -> RigidTransform:
    """Pose of a camera/source frame in the parent frame: origin at ``eye``, +z toward
    ``target``, +y (image rows, down) as close as possible to ``up_hint``'s negation.

    ``up_hint`` is the parent-frame direction that should appear at the *top* of the image.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    nz = np.linalg.norm(z)
    if nz == 0:
        raise GeometryError("look_at: eye and target coincide")
    z = z / nz
    down = -np.asarray(up_hint, dtype=np.float64)
    y = down - z * (down @ z)
    ny = np.linalg.norm(y)
    if ny < 1e-9:
        raise GeometryError("look_at: up hint is parallel to the viewing direction")
    y = y / ny
    x = np.cross(y, z)
    return RigidTransform.from_rt(np.column_stack([x, y, z]), eye)


# -- pinhole projection ---------------------------------------------------------------

def intrinsics(f_px: float, cx: float, cy: float) -> np.ndarray:
    """``K = [[f,0,cx],[0,f,cy],[0,0,1]]`` (f in pixels)."""
    return np.array([[f_px, 0.0, cx], [0.0, f_px, cy], [0.0, 0.0, 1.0]])


def scale_intrinsics(K: np.ndarray, s: float) -> np.ndarray:
    """Intrinsics of the same field of view rendered at scale ``s``: f' = f s, c' = (c+0.5) s - 0.5."""
    K = np.asarray(K, dtype=np.float64)
    out = K.copy()
    out[0, 0] *= s
    out[1, 1] *= s
    out[0, 1] *= s
    out[0, 2] = (K[0, 2] + 0.5) * s - 0.5
    out[1, 2] = (K[1, 2] + 0.5) * s - 0.5
    return out


def validate_intrinsics(K, what: str = "K") -> np.ndarray:
    K = _as_matrix(K, (3, 3), what)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise GeometryError(f"{what}: focal length must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    if np.abs(K[2] - np.array([0.0, 0.0, 1.0])).max() > 1e-9 or K[1, 0] != 0:
        raise GeometryError(f"{what}: must be upper triangular with last row 0 0 1")
    return K


def projection_matrix(K, T_b_source: RigidTransform) -> np.ndarray:
    """3x4 ``P = K [R^-1 | -R^-1 t]`` projecting points of frame b (paper eq. 3)."""
    inv = T_b_source.inverse().matrix
    return np.asarray(K, dtype=np.float64) @ inv[:3, :]


def project(K, T_b_source: RigidTransform, points_b) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) points of frame b. Returns ``(uv (N, 2), valid (N,))``;
    valid is False for points not in front of the source (depth <= 0), whose uv is NaN."""
    pts = np.atleast_2d(np.asarray(points_b, dtype=np.float64))
    cam = T_b_source.inverse() @ pts
    x = cam @ np.asarray(K, dtype=np.float64).T
    depth = x[:, 2]
    valid = depth > 1e-9
    uv = np.full((pts.shape[0], 2), np.nan)
    uv[valid] = x[valid, :2] / depth[valid, None]
    return uv, valid


def backproject_ray(K, T_b_source: RigidTransform, uv) -> tuple[np.ndarray, np.ndarray]:
    """Ray through pixel(s) ``uv``: returns (origin (3,), unit directions (N, 3)) in frame b."""
    uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
    h = np.column_stack([uv, np.ones(len(uv))])
    d = h @ np.linalg.inv(np.asarray(K, dtype=np.float64)).T
    d = T_b_source.apply_vector(d)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return T_b_source.t.copy(), d


# -- distances and averaging ---------------------------------------------------------

def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix in degrees, in [0, 180]."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def pose_distance(a: RigidTransform, b: RigidTransform) -> tuple[float, float]:
    """(translation distance mm, rotation angle deg) between two poses of the same frame."""
    return float(np.linalg.norm(a.t - b.t)), rotation_angle_deg(a.R.T @ b.R)


def average_rotations(rotations: Sequence[np.ndarray] | Iterable[np.ndarray]) -> np.ndarray:
    """Chordal L2 mean of rotation matrices: the SO(3) projection (SVD) of their sum."""
    rs = np.asarray(rotations if isinstance(rotations, np.ndarray) else list(rotations), dtype=np.float64)
    if rs.ndim != 3 or rs.shape[1:] != (3, 3) or len(rs) == 0:
        raise GeometryError("average_rotations: need a non-empty list of 3x3 matrices")
    u, _, vt = np.linalg.svd(rs.sum(axis=0))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def average_transforms(transforms: Sequence[RigidTransform]) -> RigidTransform:
    """Chordal L2 rotation mean and arithmetic mean of translations."""
    ts = list(transforms)
    if not ts:
        raise GeometryError("average_transforms: empty list")
    R = average_rotations([t.R for t in ts])
    return RigidTransform.from_rt(R, np.mean([t.t for t in ts], axis=0))


def rotation_angles_deg(R0: np.ndarray, Rs: np.ndarray) -> np.ndarray:
    """Angles (deg) between ``R0`` and each of the stacked rotations ``Rs`` (n, 3, 3)."""
    c = (np.einsum("ij,nij->n", R0, Rs) - 1.0) / 2.0        # trace(R0^T R) per rotation
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def median_pose(Rs: np.ndarray, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Robust pose of stacked rotations (n, 3, 3) and translations (n, 3), vectorised (the
    tracking watchdog runs it for every frame): the chordal mean of the rotations closest
    (by angle) to their chordal mean, and the component-wise median translation."""
    ang = rotation_angles_deg(average_rotations(Rs), Rs)
    return average_rotations(Rs[ang <= np.median(ang)]), np.median(ts, axis=0)


def perturbed(T: RigidTransform, n6, noise_mm: float, noise_deg: float) -> RigidTransform:
    """``T`` with tracker-style noise from six standard normals ``n6``: a translation whose
    3D RMS is ``noise_mm`` and a rotation about the marker's own origin whose RMS angle is
    ``noise_deg`` (per-axis sigma = RMS / sqrt(3))."""
    n = np.asarray(n6, dtype=np.float64).reshape(6) / np.sqrt(3.0)
    rv = n[3:] * noise_deg
    ang = float(np.linalg.norm(rv))
    R = rotation_about(rv, ang) if ang > 0 else np.eye(3)
    m = np.eye(4)
    m[:3, :3] = T.R @ R
    m[:3, 3] = T.t + n[:3] * noise_mm
    return RigidTransform(m)           # rigid by construction


def median_transform(transforms: Sequence[RigidTransform]) -> RigidTransform:
    """:func:`median_pose` of a list of poses; used to take a shot's pose from a window."""
    ts = list(transforms)
    if not ts:
        raise GeometryError("median_transform: empty list")
    R, t = median_pose(np.stack([T.R for T in ts]), np.stack([T.t for T in ts]))
    return RigidTransform.from_rt(R, t)
