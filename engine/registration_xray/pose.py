"""Pose parameters of the 2D/3D registration and the target-error measures that judge it.

The six parameters ``x = (tx, ty, tz, rx, ry, rz)`` (mm, degrees) move the start
``T_P_Pre0`` by a rigid motion in the patient-marker frame P: rotate by the rotation
vector ``(rx, ry, rz)`` (degrees, about the axes of P) about the anatomy's centre ``c_P``,
then translate by ``t``:  ``T_P_Pre(x) = D(x) @ T_P_Pre0`` with
``D(x) = [R | c_P + t - R c_P]``. Rotating about the anatomy (not the CT's origin, which
may lie 300 mm away) keeps rotation and translation nearly independent; at 57 mm from the
centre 1° moves a point ~1 mm, so mm and degrees have similar sensitivity.

Target error: the mean distance between where two poses put points of the anatomy (the
CT frame); ``target_points`` spreads them 40-70 mm around the centre. ``in_plane_error_mm``
measures what one shot can see: the mean image displacement of those points, in mm at the
anatomy's depth. Pure numpy; any thread.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from engine.geometry import RigidTransform, project


def delta(x) -> np.ndarray:
    """4x4 of the rigid motion ``D(x)`` about the origin of the centred frame (rotation
    vector in degrees, translation in mm); compose with :class:`CentredPose`."""
    x = np.asarray(x, dtype=np.float64)
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(np.radians(x[3:6])).as_matrix()
    m[:3, 3] = x[:3]
    return m


class CentredPose:
    """``T_P_Pre(x)`` for parameter vectors ``x`` around a start pose and an anatomy centre.

    ``centre_pre``: the anatomy's centre in the CT frame (LPS mm), e.g. :func:`anatomy_centre`.
    """

    def __init__(self, T_P_Pre0: RigidTransform, centre_pre):
        self.T0 = T_P_Pre0
        self.centre_pre = np.asarray(centre_pre, dtype=np.float64).reshape(3)
        self.centre_P = T_P_Pre0 @ self.centre_pre
        self._to_c = np.eye(4)
        self._to_c[:3, 3] = -self.centre_P
        self._from_c = np.eye(4)
        self._from_c[:3, 3] = self.centre_P

    def matrix(self, x) -> np.ndarray:
        return self._from_c @ delta(x) @ self._to_c @ self.T0.matrix

    def T_P_Pre(self, x) -> RigidTransform:
        m = self.matrix(x)
        m[3] = (0.0, 0.0, 0.0, 1.0)
        return RigidTransform(m)

    def params(self, T_P_Pre: RigidTransform) -> np.ndarray:
        """The ``x`` with ``T_P_Pre(x) == T_P_Pre`` (rotation angle < 180°)."""
        D = self._to_c @ T_P_Pre.matrix @ self.T0.inverse().matrix @ self._from_c
        rv = np.degrees(Rotation.from_matrix(D[:3, :3]).as_rotvec())
        return np.concatenate([D[:3, 3], rv])


def anatomy_centre(volume, bone_hu: float = 150.0) -> np.ndarray:
    """Centroid (CT frame, LPS mm) of the voxels at or above ``bone_hu``; the volume's
    centre when there are too few. Subsampled 2x per axis (a centre, not a measurement)."""
    hu = volume.hu[::2, ::2, ::2]
    idx = np.argwhere(hu >= bone_hu)
    if len(idx) < 50:
        return volume.center_lps()
    return volume.index_to_lps(idx.mean(axis=0) * 2.0)


def target_points(centre, radii=(40.0, 55.0, 70.0), per_radius: int = 20) -> np.ndarray:
    """Points on spheres of ``radii`` (mm) about ``centre``, evenly spread (Fibonacci
    spirals, each radius turned so points do not line up), shape (len(radii) * n, 3)."""
    n = int(per_radius)
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    r = np.sqrt(1.0 - z * z)
    out = []
    for i, rad in enumerate(radii):
        phi = np.pi * (3.0 - np.sqrt(5.0)) * k + 2.0 * i
        out.append(np.column_stack([r * np.cos(phi), r * np.sin(phi), z]) * rad)
    return np.asarray(centre, dtype=np.float64) + np.concatenate(out)


def target_error_mm(T_a: RigidTransform, T_b: RigidTransform, points_pre) -> float:
    """Mean distance (mm) between ``T_a @ p`` and ``T_b @ p`` over ``points_pre``."""
    return float(np.linalg.norm((T_a @ points_pre) - (T_b @ points_pre), axis=1).mean())


def in_plane_error_mm(K, T_P_source: RigidTransform, T_a: RigidTransform,
                      T_b: RigidTransform, points_pre) -> float:
    """Mean image displacement of ``points_pre`` between poses ``T_a`` and ``T_b`` of the
    CT in one shot (``K``, ``T_P_source``), in mm at the points' mean depth — what that
    shot alone can see (a shift along its beam is nearly invisible to it)."""
    pa = T_a @ points_pre
    uv_a, ok_a = project(K, T_P_source, pa)
    uv_b, ok_b = project(K, T_P_source, T_b @ points_pre)
    ok = ok_a & ok_b
    if not ok.any():
        return float("inf")
    depth = float(np.mean((T_P_source.inverse() @ pa[ok])[:, 2]))
    f = float(np.sqrt(K[0, 0] * K[1, 1]))
    return float(np.linalg.norm(uv_a[ok] - uv_b[ok], axis=1).mean() * depth / f)
