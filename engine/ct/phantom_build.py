"""Voxelise the phantom: bones (2 mm cortex over cancellous), soft tissue, air -> HU grid.

The grid is axis-aligned LPS (i -> +x, j -> +y, k -> +z), symmetric in x about 0 so the
patient-left half is computed once and mirrored. HU are int16 (like a scanner's).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import ndimage as ndi

from engine.ct import phantom_frame as pf
from engine.ct.phantom_bones import s1_endplate_plate, sacrum
from engine.ct.phantom_hip import femur, hip_bone
from engine.ct.phantom_sdf import F, block_of

FOV_HALF_X = 200.0                 # mm: x in [-200, 200]
FOV_Y = (-150.0, 145.0)            # anterior .. posterior (the reference frame's star at y = 135)
FOV_Z = (-140.0, 120.0)            # inferior .. superior
BONE_BOX = ((0.0, -95.0, -140.0), (150.0, 80.0, 100.0))
HU_AIR, HU_FAT, HU_MUSCLE = -1000, -100, 40
HU_CORTEX, HU_CANCELLOUS = 1400, 290
NOISE_SEED = 20240613
# Skin outline vs z: half width (x), anterior and posterior skin y (mm), from typical
# adult pelvic CT (hips ~37 cm wide, ~22 cm deep; buttocks behind the ischia).
SKIN = ((-140, 172, -100, 108), (-100, 180, -104, 116), (-60, 184, -108, 120),
        (-20, 178, -110, 112), (20, 172, -116, 104), (60, 166, -126, 100), (120, 160, -134, 98))
FAT_MM = 18.0


def grid_axes(voxel_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """1D voxel-centre coordinates (x, y, z) in mm; x is symmetric about 0."""
    h = float(voxel_mm)
    nx = int(round(FOV_HALF_X / h))
    x = h * np.arange(-nx, nx + 1)
    y = FOV_Y[0] + h * np.arange(int(round((FOV_Y[1] - FOV_Y[0]) / h)) + 1)
    z = FOV_Z[0] + h * np.arange(int(round((FOV_Z[1] - FOV_Z[0]) / h)) + 1)
    return x.astype(F), y.astype(F), z.astype(F)


@lru_cache(maxsize=2)
def bone_parts(closed: bool = False):
    """(sacrum, hip, femur) parts; ``closed`` leaves the SI joint shut (one body).

    Cached: parts are never modified after construction.
    """
    gap = 0.0 if closed else pf.SI_GAP_MM
    return sacrum(gap=gap), hip_bone(gap=gap), femur()


def bone_sdf(pts, closed: bool = True) -> np.ndarray:
    """SDF (mm, < 0 in bone) of sacrum + hip bone at LPS points (N, 3), either side."""
    p = np.array(pts, dtype=np.float64).reshape(-1, 3)
    p[:, 0] = np.abs(p[:, 0])
    sac, hip, _ = bone_parts(closed)
    return np.minimum(sac.eval_points(p), hip.eval_points(p))


def _skin_sdf(x, y, z):
    """Approximate SDF of the body outline (superellipse per axial slice)."""
    zs, w, ya, yp = (np.asarray(c, float) for c in zip(*SKIN))
    a = np.interp(z, zs, w).astype(F)
    yc = np.interp(z, zs, (ya + yp) / 2).astype(F)
    b = np.interp(z, zs, (yp - ya) / 2).astype(F)
    p = F(2.6)
    r = ((np.abs(x) / a) ** p + (np.abs(y - yc) / b) ** p) ** (1 / p)
    return (r - 1.0) * np.minimum(a, b)


def _bones(axes, h):
    """Bones in the bone box: (block slices, bone mask, cortex mask, depth mm in bone)."""
    block = block_of(axes, *BONE_BOX)
    parts = bone_parts(closed=False)
    mask = np.zeros(tuple(s.stop - s.start for s in block), bool)
    dense = np.zeros_like(mask)
    plate = s1_endplate_plate()
    for part in parts:
        d = part.eval_grid(axes, block)
        mask |= d < 0
        if part.name == "sacrum":                      # the dense S1 endplate
            sub = block_of([a[b] for a, b in zip(axes, block)], *plate.bbox())
            dense[sub] = (d[sub] < 0) & (plate.sdf(*_open(axes, block, sub)) < 0)
    # mm from each bone voxel centre to the nearest non-bone one; no padding: the x = 0
    # face mirrors onto itself and the femur leaves the field of view at the bottom
    edt = ndi.distance_transform_edt(mask, sampling=h).astype(F)
    cortex = mask & ((edt < pf.CORTEX_MM + h / 2 + 1e-3) | dense)
    return block, mask, cortex, edt


def _open(axes, block, sub=None):
    """Open-grid coordinates of ``block`` (optionally of ``sub`` inside it)."""
    ax = [a[b] for a, b in zip(axes, block)]
    if sub is not None:
        ax = [a[b] for a, b in zip(ax, sub)]
    return ax[0][:, None, None], ax[1][None, :, None], ax[2][None, None, :]


def assemble(voxel_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """HU volume (int16, [i, j, k]) and its 4x4 voxel -> LPS affine."""
    h = float(voxel_mm)
    x, y, z = grid_axes(h)
    i0 = len(x) // 2                                   # index of x = 0
    axes = (x[i0:], y, z)
    rng = np.random.default_rng(NOISE_SEED)
    half = np.full((len(axes[0]), len(y), len(z)), HU_AIR, dtype=np.int16)
    for k0 in range(0, len(z), 32):                    # skin, fat, muscle, slab by slab
        ks = slice(k0, min(k0 + 32, len(z)))
        d = _skin_sdf(axes[0][:, None, None], y[None, :, None], z[None, None, ks])
        soft = np.where(d > -FAT_MM, HU_FAT, HU_MUSCLE).astype(np.float32)
        soft += F(6.0) * rng.standard_normal(soft.shape, dtype=F)
        half[:, :, ks] = np.where(d < 0, np.rint(soft), HU_AIR).astype(np.int16)
    block, mask, cortex, edt = _bones(axes, h)
    noise = rng.standard_normal(mask.shape, dtype=F)
    depth = np.maximum(edt - F(pf.CORTEX_MM), F(0.0))
    canc = np.clip(HU_CANCELLOUS + F(70.0) * np.exp(-depth / F(3.0)) + F(12.0) * noise, 255, 395)
    bone = np.where(cortex, np.clip(HU_CORTEX + F(40.0) * noise, 1250, 1550), canc)
    del noise, depth, canc
    half[block] = np.where(mask, np.rint(bone), half[block]).astype(np.int16)
    hu = np.concatenate([half[:0:-1], half], axis=0)
    affine = np.diag([h, h, h, 1.0])
    affine[:3, 3] = (x[0], y[0], z[0])
    return hu, affine
