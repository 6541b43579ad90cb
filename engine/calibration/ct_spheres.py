"""Spheres of a known diameter in a CT: the patient reference frame's markers.

1. Threshold at ``threshold_hu`` (the spheres are radio-opaque; bone cortex and metal pass
   too), then keep the *cores*: voxels at least half a radius (mm, anisotropic spacing
   respected) inside the thresholded region, labelled with ``scipy.ndimage.label``. A rod or
   a cortex thinner than the sphere has no core; a thicker rod a long one (refused as
   elongated); bone or a larger ball a large one (refused); a 2 mm skin marker none.
2. Each core is measured: the surface is found along 200 rays from its centre (the half-way
   level between the inside and the surrounding HU, trilinear), and a sphere is fitted to the
   surface points with outliers (where a post or rod leaves the sphere) dropped. Kept when the
   fitted diameter is within ``size_tol`` of the expected one, the surface points fit a sphere
   (RMS < 15 % of the radius) and they cover the sphere (few rays lost to attachments).
3. The centre is that sub-voxel fit's (robust to a rod attached to the sphere).

Step 1 runs on a copy block-averaged to about ``search_voxel_mm`` when the CT's voxels are
finer (its distance transform dominates the cost: 8 s on a 1 mm pelvis CT, 1 s at 2 mm);
step 2 always measures on the original voxels, so the centres keep its resolution.

Returns the spheres and one line per chunky object that was not one (why). LPS mm. Any thread.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_RAYS = 200


@dataclass(frozen=True)
class CTSphere:
    """A sphere found in the CT: centre (LPS mm), fitted diameter (mm), surface-fit RMS (mm),
    contrast (inside minus surrounding HU)."""

    centre_mm: tuple[float, float, float]
    diameter_mm: float
    fit_rms_mm: float
    contrast_hu: float


@dataclass(frozen=True)
class SphereSearch:
    spheres: tuple[CTSphere, ...]
    rejected: tuple[str, ...]
    threshold_hu: float


def _rays(n: int = N_RAYS) -> np.ndarray:
    """Unit vectors spread evenly over the sphere (Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5 ** 0.5) * k
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _sample(volume, pts_mm: np.ndarray) -> np.ndarray:
    from scipy.ndimage import map_coordinates

    ijk = volume.lps_to_index(pts_mm.reshape(-1, 3))
    return map_coordinates(volume.hu, ijk.T, order=1, mode="nearest").reshape(pts_mm.shape[:-1])


def _fit_sphere(p: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic least-squares sphere through points (centre, radius)."""
    A = np.column_stack([2 * p, np.ones(len(p))])
    x = np.linalg.lstsq(A, np.sum(p * p, axis=1), rcond=None)[0]
    c = x[:3]
    return c, float(np.sqrt(max(x[3] + c @ c, 0.0)))


def measure_sphere(volume, centre_mm, radius_mm: float):
    """Surface-fit a sphere near ``centre_mm``: (centre, radius, fit RMS, fraction of rays
    kept, contrast HU), or None when no surface is found."""
    c = np.asarray(centre_mm, dtype=np.float64)
    dirs = _rays()
    step = 0.1
    for _ in range(2):                                  # the second pass from the refined centre
        s = np.arange(0.3 * radius_mm, 1.8 * radius_mm, step)
        prof = _sample(volume, c[None, None, :] + dirs[:, None, :] * s[None, :, None])   # rays x s
        inside = float(np.median(_sample(volume, c + 0.3 * radius_mm * dirs)))
        outside = float(np.median(prof[:, -1]))
        level = 0.5 * (inside + outside)
        below = prof < level
        first = np.argmax(below, axis=1)
        ok = below.any(axis=1) & (first > 0)
        if ok.sum() < 0.3 * len(dirs):
            return None
        i = first[ok]
        a, b = prof[ok, i - 1], prof[ok, i]
        frac = (a - level) / np.maximum(a - b, 1e-6)
        pts = c + dirs[ok] * (s[i - 1] + frac * step)[:, None]
        keep = np.ones(len(pts), bool)
        for _ in range(3):                              # drop rays leaving along a post or rod
            cc, r = _fit_sphere(pts[keep])
            e = np.linalg.norm(pts - cc, axis=1) - r
            mad = 1.4826 * np.median(np.abs(e[keep] - np.median(e[keep])))
            keep = np.abs(e) <= max(3.0 * mad, 0.05 * radius_mm)
            if keep.sum() < 20:
                return None
        cc, r = _fit_sphere(pts[keep])
        rms = float(np.sqrt(np.mean((np.linalg.norm(pts[keep] - cc, axis=1) - r) ** 2)))
        c = cc
    return c, r, rms, float(keep.sum()) / len(dirs), inside - outside


def _coarse(volume, voxel_mm: float):
    """``volume`` block-averaged (integer factors per axis) to voxels of about ``voxel_mm``
    (itself when already that coarse)."""
    from engine.ct.volume import Volume

    f = np.maximum(1, np.floor(voxel_mm / volume.spacing + 1e-6).astype(int))
    if np.all(f == 1):
        return volume
    n = (np.array(volume.shape) // f) * f
    hu = np.asarray(volume.hu)[: n[0], : n[1], : n[2]].astype(np.float32)
    hu = hu.reshape(n[0] // f[0], f[0], n[1] // f[1], f[1], n[2] // f[2], f[2]).mean(axis=(1, 3, 5))
    aff = np.array(volume.affine, dtype=np.float64)
    aff[:3, 3] = aff[:3, :3] @ ((f - 1) / 2.0) + aff[:3, 3]      # block centre
    aff[:3, :3] = aff[:3, :3] * f
    return Volume(hu, aff, {})


def find_spheres(volume, diameter_mm: float, *, threshold_hu: float = 1000.0,
                 size_tol: float = 0.15, max_candidates: int = 200,
                 search_voxel_mm: float = 2.0) -> SphereSearch:
    """Spheres of ``diameter_mm`` in ``volume`` (engine.ct.Volume); see the module docstring.
    ``search_voxel_mm``: the candidates' search grid (0: the CT's own)."""
    from scipy import ndimage as ndi

    r = diameter_mm / 2.0
    full = volume
    volume = _coarse(volume, min(float(search_voxel_mm), 0.5 * r)) if search_voxel_mm > 0 else volume
    mask = np.asarray(volume.hu) >= threshold_hu
    if not mask.any():
        return SphereSearch((), (), threshold_hu)
    edt = ndi.distance_transform_edt(mask, sampling=volume.spacing)
    core = edt >= 0.5 * r
    labels, n = ndi.label(core, structure=np.ones((3, 3, 3)))
    spheres, rejected = [], []
    voxel_mm3 = float(np.prod(volume.spacing))
    if n > max_candidates:
        rejected.append(f"{n} candidate objects above {threshold_hu:g} HU: only the "
                        f"{max_candidates} largest examined")
    sizes = ndi.sum_labels(core, labels, index=np.arange(1, n + 1)) if n else np.zeros(0)
    order = np.argsort(-sizes)[:max_candidates]
    cores = ndi.find_objects(labels)
    # a ball of radius r has a core ball of r/2; allow for partial volume and noise, and for
    # coarse voxels (a voxel's centre decides for all of it: the core grows by half a voxel)
    core_max = 3.0 * (4.0 / 3.0) * np.pi * (0.5 * r + max(0.0, 0.5 * float(volume.spacing.max()) - 0.5)) ** 3
    for k in order:
        sl = cores[k]
        idx = np.argwhere(labels[sl] == k + 1) + [s.start for s in sl]
        centre = volume.index_to_lps(idx.mean(axis=0))
        where = "(" + ", ".join(f"{v:.0f}" for v in centre) + ")"
        xyz = volume.index_to_lps(idx)
        if sizes[k] * voxel_mm3 > core_max:
            rejected.append(f"object at {where} mm is {np.ptp(xyz, axis=0).max():.0f} mm across: "
                            f"larger than a {diameter_mm:g} mm sphere (bone?)")
            continue
        if len(xyz) > 3:     # a sphere's core is a ball of ~r across; a rod's is a line
            axis = np.linalg.svd(xyz - xyz.mean(axis=0), full_matrices=False)[2][0]
            length = float(np.ptp(xyz @ axis))
            if length > 1.5 * r + 2.0 * float(volume.spacing.max()):
                rejected.append(f"object at {where} mm is elongated ({length + r:.0f} mm long): a rod?")
                continue
        m = measure_sphere(full, centre, r)
        if m is None:
            rejected.append(f"object at {where} mm has no sphere surface")
            continue
        c, rad, rms, cover, contrast = m
        where = "(" + ", ".join(f"{v:.0f}" for v in c) + ")"
        if abs(2 * rad - diameter_mm) > size_tol * diameter_mm:
            rejected.append(f"sphere at {where} mm is {2 * rad:.1f} mm across, not {diameter_mm:g} mm")
        elif rms > 0.15 * r or cover < 0.6:
            rejected.append(f"object at {where} mm is not a sphere (surface fit RMS {rms:.2f} mm, "
                            f"{100 * cover:.0f} % of its surface)")
        else:
            spheres.append(CTSphere(tuple(float(v) for v in c), 2 * rad, rms, contrast))
    return SphereSearch(tuple(spheres), tuple(rejected), threshold_hu)
