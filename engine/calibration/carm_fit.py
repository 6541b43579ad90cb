"""The numerical steps of the C-arm calibration: projection, assignment costs, per-shot PnP
and the joint least-squares fit of ``T_C_Source`` (optionally with ``K``).

Frames and units as in :mod:`engine.calibration.carm`: points in the gantry frame C (mm),
pixels (u, v). Pure functions; any thread.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.geometry import RigidTransform


def points_in_C(T_S_C: RigidTransform, T_S_Cali: RigidTransform, spheres_Cali) -> np.ndarray:
    """Sphere centres in the gantry frame: ``inv(T_S_C) · T_S_Cali · P_i`` (N, 3) mm."""
    return (T_S_C.inverse() @ T_S_Cali) @ np.asarray(spheres_Cali, dtype=np.float64)


def project_points(K, T_C_Source: RigidTransform, X_C) -> np.ndarray:
    """(N, 2) pixels of gantry-frame points seen from the source (points behind it: NaN)."""
    cam = (np.asarray(X_C, dtype=np.float64) - T_C_Source.t) @ T_C_Source.R
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (cam @ np.asarray(K).T)[:, :2] / z[:, None]
    uv[z <= 1e-9] = np.nan
    return uv


def assignment_costs(K, T_C_Source: RigidTransform, X_C, blobs_uv, perms) -> np.ndarray:
    """RMS reprojection error (px) of each assignment ``perms[k]`` (sphere i <-> blob
    ``perms[k][i]``), for every row of ``perms`` (n!, N)."""
    pred = project_points(K, T_C_Source, X_C)
    d2 = np.sum((pred[:, None, :] - np.asarray(blobs_uv)[None, :, :]) ** 2, axis=2)   # sphere x blob
    d2 = np.where(np.isfinite(d2), d2, 1e12)
    n = pred.shape[0]
    return np.sqrt(d2[np.arange(n)[None, :], perms].mean(axis=1))


def pnp_candidates(spheres_Cali, blobs_uv, K, perms, keep: int = 2) -> list[tuple[RigidTransform, float]]:
    """``T_Source_Cali`` from each assignment in ``perms`` by SQPnP refined with
    Levenberg-Marquardt; the ``keep`` best (pose, RMS px), best first."""
    import cv2

    obj = np.ascontiguousarray(spheres_Cali, dtype=np.float64)
    uv = np.asarray(blobs_uv, dtype=np.float64)
    Kd = np.asarray(K, dtype=np.float64)
    out = []
    for p in perms:
        img = np.ascontiguousarray(uv[p])
        try:
            ok, rvec, tvec = cv2.solvePnP(obj, img, Kd, None, flags=cv2.SOLVEPNP_SQPNP)
            if not ok:
                continue
            rvec, tvec = cv2.solvePnPRefineLM(obj, img, Kd, None, rvec, tvec)
        except cv2.error:
            continue
        R, _ = cv2.Rodrigues(rvec)
        T = RigidTransform.from_rt(_orthonormal(R), tvec.ravel())
        cam = obj @ T.R.T + T.t
        if np.any(cam[:, 2] <= 0):
            continue
        proj = (cam @ Kd.T)[:, :2] / cam[:, 2:3]
        out.append((T, float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=1))))))
    out.sort(key=lambda c: c[1])
    return out[:keep]


def _orthonormal(R) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt


@dataclass(frozen=True, eq=False)
class JointFit:
    """Result of :func:`joint_fit`: pose, intrinsics, RMS (px) overall and per shot, and the
    1-sigma uncertainty of the pose (3D translation mm, rotation deg) from the Jacobian."""

    T: RigidTransform
    K: np.ndarray
    rms_px: float
    shot_rms: tuple[float, ...]
    std_mm: float
    std_deg: float


def _pose(T0: RigidTransform, x) -> RigidTransform:
    from scipy.spatial.transform import Rotation

    R = T0.R @ Rotation.from_rotvec(x[:3]).as_matrix()
    return RigidTransform.from_rt(R, T0.t + T0.R @ x[3:6])


def joint_fit(T0: RigidTransform, K0, T_C_Cali_list, spheres_Cali, uv_list, refine_k: bool = False, *,
              sigma_px: float = 0.2, tracker_mm: float = 0.0, tracker_deg: float = 0.0) -> JointFit:
    """Least squares over all shots of ``project(K, T_C_Source, T_C_Cali · P_i) - uv`` for
    ``T_C_Source`` near ``T0`` (and f, cx, cy of ``K`` when ``refine_k``).

    With tracker noise (``tracker_mm``: 3D RMS, ``tracker_deg``: RMS angle of each tracked
    marker, as :func:`engine.geometry.perturbed` models it) every shot's tracked phantom pose
    gets a correction as well: a rotation about the gantry marker's origin, one about the
    phantom's, and a translation, each penalised by its tracker sigma against image
    residuals of ``sigma_px``. That is a bundle adjustment: it weighs tracker noise (the larger
    error in a lab: 0.05 deg at the gantry marker moves the phantom ~0.5 mm) against image
    noise instead of taking every tracked pose as exact. The RMS reported is the plain
    reprojection error of the result (no corrections).
    """
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    K0 = np.asarray(K0, dtype=np.float64)
    P = np.asarray(spheres_Cali, dtype=np.float64)
    n_shots, m = len(T_C_Cali_list), len(P)
    uv = np.concatenate(uv_list)
    X_plain = [T @ P for T in T_C_Cali_list]
    bundle = tracker_mm > 0 or tracker_deg > 0
    n_glob = 9 if refine_k else 6
    per = 9                                  # rotation at C, rotation at Cali, translation

    def K_of(x):
        K = K0.copy()
        if refine_k:
            K[0, 0] += x[6]
            K[1, 1] += x[6]
            K[0, 2] += x[7]
            K[1, 2] += x[8]
        return K

    def points(x):
        if not bundle:
            return np.concatenate(X_plain)
        out = []
        for k, T in enumerate(T_C_Cali_list):
            e = x[n_glob + per * k: n_glob + per * (k + 1)]
            Rc, Rk = Rotation.from_rotvec(e[:3]).as_matrix(), Rotation.from_rotvec(e[3:6]).as_matrix()
            out.append((T @ (P @ Rk.T)) @ Rc.T + e[6:9])
        return np.concatenate(out)

    def image_resid(x, X):
        r = project_points(K_of(x), _pose(T0, x), X) - uv
        return np.where(np.isfinite(r), r, 1e6).ravel()

    s_rot = max(np.radians(tracker_deg) / np.sqrt(3.0), 1e-9)        # per axis
    s_tr = max(tracker_mm * np.sqrt(2.0 / 3.0), 1e-9)                 # two markers, per axis

    def resid(x):
        r = image_resid(x, points(x)) / sigma_px
        if not bundle:
            return r
        e = x[n_glob:].reshape(n_shots, 3, 3)
        prior = np.concatenate([e[:, :2, :].reshape(n_shots, 6) / s_rot, e[:, 2, :] / s_tr], axis=1)
        return np.concatenate([r, prior.ravel()])

    n = n_glob + (per * n_shots if bundle else 0)
    scale = np.ones(n)
    scale[:3] = 1e-3
    scale[6:n_glob] = 10.0
    if bundle:
        scale[n_glob:] = np.tile([s_rot] * 6 + [s_tr] * 3, n_shots)
    # dense Levenberg-Marquardt: ~100 parameters; a wrong f hides in the source depth, a
    # long valley that the sparse trust-region solver crawls along (hundreds of Jacobians)
    m_res = 2 * len(uv) + (per * n_shots if bundle else 0)
    sol = least_squares(resid, np.zeros(n), method="lm" if m_res >= n else "trf", x_scale=scale)
    J = sol.jac
    r = image_resid(sol.x, np.concatenate(X_plain)).reshape(-1, 2)
    per_point = np.sum(r ** 2, axis=1)
    shot_rms = tuple(float(np.sqrt(c.mean())) for c in per_point.reshape(n_shots, m))
    chi2 = float(np.sum(sol.fun ** 2)) / max(1, sol.fun.size - n)
    try:
        cov = np.linalg.inv(J.T @ J) * max(chi2, 1e-12)
        std_deg = float(np.degrees(np.sqrt(np.trace(cov[:3, :3]))))
        std_mm = float(np.sqrt(np.trace(cov[3:6, 3:6])))
    except np.linalg.LinAlgError:
        std_mm = std_deg = float("inf")
    return JointFit(_pose(T0, sol.x), K_of(sol.x), float(np.sqrt(per_point.mean())), shot_rms,
                    std_mm, std_deg)
