"""Test and bench scenes for 2D/3D registration: CTs, X-ray shots from an INDEPENDENT
projector, shot folders as ``register-xray`` reads them.

The shots are not rendered by the engine's DRR kernel: a plain ray-sum with
``scipy.ndimage.map_coordinates`` (trilinear, fine fixed step along each ray), turned into
detector intensities with beam hardening, scatter (a blurred fraction of the primary),
Poisson quantum noise, a detector gain and offset, and the circular field of view (0
outside). So a registration that only matched our own renderer's quirks would fail here.

    .venv/bin/python bench/xreg_scene.py --ct phantom --out /tmp/scene [--start-mm 14] [--seed 0]

writes ``ct.nii.gz``, ``shots/NN.png`` + ``NN.json``, ``init.yaml`` (the start),
``truth.yaml`` and ``scene.json`` (target points, start error), and prints the
``register-xray`` command to run. ``--ct pelvis`` voxelises the real mean pelvis from
``../shared/data/pelvis/pelvis_mean.stl`` (read in place, never copied).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from scipy import ndimage as ndi

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from engine.ct.volume import Volume  # noqa: E402
from engine.geometry import RigidTransform, intrinsics, look_at, rotation_about  # noqa: E402

# DESIGN: the mean pelvis lives in shared/data/pelvis beside the checkout (a worktree sits
# one folder deeper than the main checkout)
MEAN_PELVIS = next((r / "shared" / "data" / "pelvis" for r in (ROOT, *ROOT.parents[:2])
                    if (r / "shared" / "data" / "pelvis").is_dir()), ROOT.parent / "shared" / "data" / "pelvis")
# the demo's registration (config/default.yaml): the truth the scenes use
T_P_PRE_TRUE = RigidTransform.from_matrix([[1, 0, 0, 0], [0, 1, 0, -150], [0, 0, 1, -60], [0, 0, 0, 1]])
SDD_MM, DETECTOR_MM, SOURCE_TO_ISO_MM = 1020.0, 298.0, 600.0


# -- CTs ------------------------------------------------------------------------------
def phantom_ct(voxel_mm: float = 1.0) -> Volume:
    from engine.ct.phantom import build_phantom

    return build_phantom(voxel_mm)[0]


def _stl_triangles(path: Path) -> np.ndarray:
    data = path.read_bytes()
    n = int(np.frombuffer(data[80:84], np.uint32)[0])
    dt = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    if len(data) != 84 + 50 * n:
        raise ValueError(f"{path}: not a binary STL")
    return np.frombuffer(data[84:], dt)["v"].astype(np.float64)


def pelvis_ct(voxel_mm: float = 1.0, stl: Path | None = None) -> Volume:
    """The real mean pelvis (STL, LPS mm) voxelised: 2 mm cortex of 1200 HU over 300 HU
    cancellous bone, in an elliptic soft-tissue body (40 HU) 40 mm beyond the bone."""
    tri = _stl_triangles(stl or MEAN_PELVIS / "pelvis_mean.stl")
    lo = tri.reshape(-1, 3).min(0) - 45.0
    hi = tri.reshape(-1, 3).max(0) + 45.0
    shape = tuple(int(np.ceil((h - l) / voxel_mm)) + 1 for l, h in zip(lo, hi))
    # inside = an odd number of surface crossings below the voxel along its +z column
    xs, ys = lo[0] + voxel_mm * np.arange(shape[0]), lo[1] + voxel_mm * np.arange(shape[1])
    i0 = np.searchsorted(xs, tri[:, :, 0].min(1))
    j0 = np.searchsorted(ys, tri[:, :, 1].min(1))
    spans = np.ceil((tri[:, :, :2].max(1) - tri[:, :, :2].min(1)).max(1) / voxel_mm).astype(int) + 1
    crossings = np.zeros((shape[0], shape[1], shape[2] + 1), np.int32)
    for span in np.unique(spans):                 # triangles of one size at a time
        t = spans == span
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        di, dj = np.meshgrid(np.arange(span), np.arange(span), indexing="ij")
        I, J = i0[t, None] + di.ravel(), j0[t, None] + dj.ravel()   # candidate columns
        inside = (I < shape[0]) & (J < shape[1])
        I, J = np.minimum(I, shape[0] - 1), np.minimum(J, shape[1] - 1)
        e1, e2 = (b - a)[:, None, :], (c - a)[:, None, :]
        det = e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]
        qx, qy = xs[I] - a[:, None, 0], ys[J] - a[:, None, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = (qx * e2[..., 1] - qy * e2[..., 0]) / det
            v = (e1[..., 0] * qy - e1[..., 1] * qx) / det
        hit = inside & (u >= 0) & (v >= 0) & (u + v < 1) & (np.abs(det) > 1e-12)
        z = a[:, None, 2] + u * e1[..., 2] + v * e2[..., 2]
        k = np.clip(np.ceil((z[hit] - lo[2]) / voxel_mm).astype(int), 0, shape[2])
        np.add.at(crossings, (I[hit], J[hit], k), 1)
    bone = (np.cumsum(crossings, axis=2)[..., :shape[2]] % 2) == 1
    bone = ndi.binary_opening(bone, iterations=1)
    shell = bone & ~ndi.binary_erosion(bone, iterations=max(1, int(round(2.0 / voxel_mm))))
    hu = np.full(shape, -1000, np.int16)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    bx, by = tri[..., 0], tri[..., 1]
    cx, cy = (bx.min() + bx.max()) / 2, (by.min() + by.max()) / 2
    rx, ry = (bx.max() - bx.min()) / 2 + 40.0, (by.max() - by.min()) / 2 + 40.0
    body = ((X - cx) / rx) ** 2 + ((Y - cy) / ry) ** 2 <= 1.0
    hu[body] = 40
    hu[bone] = 300
    hu[shell] = 1200
    aff = np.diag([voxel_mm, voxel_mm, voxel_mm, 1.0])
    aff[:3, 3] = lo
    return Volume(hu, aff, {"format": "pelvis_mean.stl", "voxel_mm": voxel_mm})


# -- the independent projector ----------------------------------------------------------
def mu_volume(vol: Volume) -> np.ndarray:
    """μ (mm⁻¹) per voxel, DESIGN.md's mono model: 0.0206 · max(0, 1 + HU/1000)."""
    return (0.0206 * np.maximum(0.0, 1.0 + vol.hu.astype(np.float32) / 1000.0)).astype(np.float32)


def raysum(mu: np.ndarray, affine: np.ndarray, K, width: int, height: int,
           T_pre_source: RigidTransform, step_mm: float = 0.5) -> np.ndarray:
    """∫μ dl per pixel (H, W) by trilinear map_coordinates every ``step_mm`` along each ray
    (voxel centres at the grid; zero beyond the outermost centres ± half a voxel)."""
    idx_from_lps = np.linalg.inv(affine)
    M = idx_from_lps @ T_pre_source.matrix
    kinv = np.linalg.inv(np.asarray(K, float))
    n = np.array(mu.shape, float)
    out = np.zeros((height, width))
    vv, uu = np.mgrid[0:height, 0:width]
    for r0 in range(0, height, 16):
        sl = slice(r0, min(height, r0 + 16))
        pix = np.stack([uu[sl].ravel(), vv[sl].ravel(), np.ones(uu[sl].size)], 1)
        d = pix @ kinv.T
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = M[:3, 3]
        di = d @ M[:3, :3].T                      # index units per mm
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-0.5 - o) / di
            t2 = (n - 0.5 - o) / di
        tmin = np.nanmax(np.where(np.isfinite(t1), np.minimum(t1, t2), -np.inf), axis=1)
        tmax = np.nanmin(np.where(np.isfinite(t1), np.maximum(t1, t2), np.inf), axis=1)
        tmin = np.maximum(tmin, 0.0)
        hit = tmax > tmin
        if not hit.any():
            continue
        t_lo, t_hi = tmin[hit].min(), tmax[hit].max()
        ts = np.arange(t_lo + step_mm / 2, t_hi, step_mm)
        acc = np.zeros(len(pix))
        for t_chunk in np.array_split(ts, max(1, len(ts) // 200)):
            pts = o[None, None, :] + t_chunk[None, :, None] * di[:, None, :]
            vals = ndi.map_coordinates(mu, pts.reshape(-1, 3).T, order=1, mode="constant", cval=0.0)
            acc += vals.reshape(len(pix), len(t_chunk)).sum(1) * step_mm
        out[sl] = acc.reshape(-1, width)
    return out


def detector_image(L: np.ndarray, rng: np.random.Generator, *, photons: float = 4000.0,
                   scatter: float = 0.25, hardening: float = 0.04, gain: float = 7.3,
                   offset: float = 120.0, bits: int = 16) -> np.ndarray:
    """Detector intensities (uint8/uint16, brighter = less attenuated) from line integrals:
    beam hardening ``p = L / (1 + h L)``, primary ``exp(-p)`` plus scatter (``scatter`` ×
    the primary blurred over ~1/8 of the image), Poisson quanta at ``photons`` per pixel
    unattenuated, then ``gain · counts + offset``; 0 outside the inscribed circle."""
    H, W = L.shape
    primary = np.exp(-L / (1.0 + hardening * L))
    scat = scatter * ndi.gaussian_filter(primary, max(H, W) / 8.0, mode="nearest")
    counts = rng.poisson(photons * (primary + scat))
    top = 255 if bits == 8 else 65535
    img = np.clip(gain * counts + offset, 1, top)
    if bits == 8:
        img = img * (254.0 / img.max()) + 1
    yy, xx = np.mgrid[0:H, 0:W]
    r = min(H, W) / 2.0
    img[np.hypot(xx - (W - 1) / 2, yy - (H - 1) / 2) > r - 0.5] = 0
    return np.round(img).astype(np.uint8 if bits == 8 else np.uint16)


# -- views and poses --------------------------------------------------------------------
def carm_K(n_px: int) -> np.ndarray:
    return intrinsics(SDD_MM / (DETECTOR_MM / n_px), (n_px - 1) / 2.0, (n_px - 1) / 2.0)


def view_pose(target_pre, tilt_deg: float, roll_deg: float = 0.0) -> RigidTransform:
    """T_pre_source of a view through ``target_pre``: AP (source anterior, ray +y) tilted
    caudally by ``tilt_deg`` (inlet ~25°) about the patient's left-right axis and rolled by
    ``roll_deg`` about the superior axis; superior at the top of the image."""
    d = rotation_about([0, 0, 1], roll_deg) @ rotation_about([1, 0, 0], -tilt_deg) @ np.array([0.0, 1.0, 0.0])
    eye = np.asarray(target_pre, float) - SOURCE_TO_ISO_MM * d
    return look_at(eye, target_pre, np.array([0.0, 0.0, 1.0]))


def random_offset(rng: np.random.Generator, max_mm: float, max_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(translation mm, rotation vector deg) uniform in magnitude up to the limits, random
    directions."""
    def vec(m):
        v = rng.standard_normal(3)
        return v / np.linalg.norm(v) * m
    return vec(rng.uniform(0, max_mm)), vec(rng.uniform(0, max_deg))


def perturb(T_P_Pre: RigidTransform, centre_pre, t_mm, rotvec_deg) -> RigidTransform:
    """``T_P_Pre`` moved by a rotation about the anatomy's centre and a translation (P)."""
    from engine.registration_xray.pose import CentredPose

    return CentredPose(T_P_Pre, centre_pre).T_P_Pre(np.concatenate([t_mm, rotvec_deg]))


def start_with_error(T_true: RigidTransform, centre_pre, target_mm: float, rng,
                     deg_per_mm: float = 0.6) -> RigidTransform:
    """A start whose mean target error (points 40-70 mm around the centre) is ``target_mm``:
    random directions, rotation ``deg_per_mm`` degrees per mm of translation, scaled."""
    from engine.registration_xray.pose import target_error_mm, target_points

    pts = target_points(centre_pre)
    t, r = random_offset(rng, 1.0, 1.0)
    t, r = t / np.linalg.norm(t), r / np.linalg.norm(r) * deg_per_mm
    lo, hi = 0.0, 100.0
    for _ in range(60):                  # bisection on the scale
        mid = (lo + hi) / 2
        e = target_error_mm(perturb(T_true, centre_pre, t * mid, r * mid), T_true, pts)
        lo, hi = (mid, hi) if e < target_mm else (lo, mid)
    return perturb(T_true, centre_pre, t * lo, r * lo)


# -- writing a scene --------------------------------------------------------------------
def write_reg(path: Path, T: RigidTransform) -> None:
    import yaml

    path.write_text(yaml.safe_dump({"registration": {"state": "known", "T_P_Pre": T.to_list()}}))


def write_shot(folder: Path, name: str, image: np.ndarray, K, T_P_source: RigidTransform) -> None:
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / f"{name}.png"), image)
    (folder / f"{name}.json").write_text(json.dumps({
        "K": np.asarray(K).tolist(), "width": int(image.shape[1]), "height": int(image.shape[0]),
        "T_P_source": T_P_source.to_list()}))


def make_shots(vol: Volume, views: dict, n_px: int, rng, step_mm: float = 0.5,
               T_P_Pre: RigidTransform = T_P_PRE_TRUE, **detector) -> dict:
    """name -> (image, K, T_P_source) for ``views`` (name -> T_pre_source)."""
    mu = mu_volume(vol)
    K = carm_K(n_px)
    out = {}
    for name, T_pre_source in views.items():
        L = raysum(mu, vol.affine, K, n_px, n_px, T_pre_source, step_mm)
        out[name] = (detector_image(L, rng, **detector), K, T_P_Pre @ T_pre_source)
    return out


def main(argv=None) -> int:
    import argparse

    from engine.ct.io import save_nifti
    from engine.registration_xray.pose import anatomy_centre, target_error_mm, target_points

    ap = argparse.ArgumentParser(description="write a register-xray scene")
    ap.add_argument("--ct", choices=("phantom", "pelvis"), default="phantom")
    ap.add_argument("--voxel", type=float, default=1.0)
    ap.add_argument("--px", type=int, default=512)
    ap.add_argument("--step", type=float, default=0.5, help="ray-sum step (mm)")
    ap.add_argument("--start-mm", type=float, default=14.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    rng = np.random.default_rng(a.seed)
    vol = phantom_ct(a.voxel) if a.ct == "phantom" else pelvis_ct(a.voxel)
    centre = anatomy_centre(vol)
    a.out.mkdir(parents=True, exist_ok=True)
    save_nifti(vol, a.out / "ct.nii.gz")
    views = {"01": view_pose(centre, 0.0), "02": view_pose(centre, 25.0)}
    for name, (img, K, T) in make_shots(vol, views, a.px, rng, a.step).items():
        write_shot(a.out / "shots", name, img, K, T)
    start = start_with_error(T_P_PRE_TRUE, centre, a.start_mm, rng)
    write_reg(a.out / "init.yaml", start)
    write_reg(a.out / "truth.yaml", T_P_PRE_TRUE)
    pts = target_points(centre)
    (a.out / "scene.json").write_text(json.dumps({
        "ct": a.ct, "centre_pre": centre.tolist(), "target_points_pre": pts.tolist(),
        "start_error_mm": target_error_mm(start, T_P_PRE_TRUE, pts)}))
    print(f".venv/bin/python main.py register-xray --ct {a.out}/ct.nii.gz --shots {a.out}/shots "
          f"--init {a.out}/init.yaml --out {a.out}/reg.yaml --json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
