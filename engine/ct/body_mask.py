"""The patient in a CT, without the table: what the 3D view's bone surface is made from.

A clinical CT holds the scanner table (carbon fibre and foam, metal rails and ribs of a few
hundred HU), cushions, cables and positioning aids; thresholded at a bone level they draw a
ribbed wall of "bone" under the patient. The body is the largest connected region above
``air_hu`` once everything thinner than ``bridge_mm`` (12 mm) is opened away: a table top is
two carbon skins of a few mm over a foam core (below ``air_hu``), its ribs and the cushions
and cables between it and the patient are thin too, so the patient lying on it comes apart
from it; the rails that survive are separate, smaller pieces. The body's inside air (lungs,
bowel gas) is filled slice by slice. The opening keeps the body's smooth surface where it
is (only features thinner than ``bridge_mm`` go: none of them bone of interest), so no
dilation is needed — one would bring the table's top skin back where the patient lies on
it. Everything outside is set to air.

Computed on a grid of at most ``voxel_mm`` (the surface needs shape, not every voxel).
Pure numpy / scipy.ndimage; any thread.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def _ball(radius_vox) -> np.ndarray:
    r = np.maximum(1, np.round(np.asarray(radius_vox, float)).astype(int))
    g = np.ogrid[tuple(slice(-k, k + 1) for k in r)]
    return sum((x / max(k, 1e-9)) ** 2 for x, k in zip(g, np.asarray(radius_vox, float))) <= 1.0


def body_mask(hu: np.ndarray, spacing, air_hu: float = -500.0, bridge_mm: float = 12.0,
              axial_axis: int = 2) -> np.ndarray:
    """Boolean mask of the patient's body (same shape as ``hu``): the largest component above
    ``air_hu`` after an opening of ``bridge_mm`` (mm, per axis from ``spacing``), holes in
    each slice across ``axial_axis`` filled."""
    spacing = np.asarray(spacing, float)
    above = np.asarray(hu) > air_hu
    if not above.any():
        return above
    ball = _ball(0.5 * bridge_mm / spacing)
    opened = ndimage.binary_opening(above, structure=ball)
    lab, n = ndimage.label(opened)
    if n == 0:
        return np.zeros_like(above)
    sizes = ndimage.sum_labels(opened, lab, index=np.arange(1, n + 1))
    body = lab == (1 + int(np.argmax(sizes)))       # (the opening keeps a smooth body's surface as it is)
    filled = np.empty_like(body)
    for i in range(body.shape[axial_axis]):
        sl = [slice(None)] * body.ndim
        sl[axial_axis] = i
        filled[tuple(sl)] = ndimage.binary_fill_holes(body[tuple(sl)])
    return filled


def downsample(hu: np.ndarray, affine: np.ndarray, voxel_mm: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Block-average ``hu`` to voxels of at most ``voxel_mm``; returns ``(hu, affine)`` of the
    coarse grid (its voxel centres at the blocks' centres)."""
    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    f = np.maximum(1, np.floor(voxel_mm / spacing).astype(int))
    if not (f > 1).any():
        return np.asarray(hu, np.float32), np.asarray(affine, float)
    n = (np.array(hu.shape) // f) * f
    v = np.asarray(hu[: n[0], : n[1], : n[2]], dtype=np.float32)
    v = v.reshape(n[0] // f[0], f[0], n[1] // f[1], f[1], n[2] // f[2], f[2]).mean(axis=(1, 3, 5))
    a = np.array(affine, float)
    a[:3, :3] = affine[:3, :3] * f
    a[:3, 3] = affine[:3, :3] @ ((f - 1) / 2.0) + affine[:3, 3]
    return v, a


def surface_volume(hu: np.ndarray, affine: np.ndarray, voxel_mm: float = 2.0,
                   air_hu: float = -500.0) -> tuple[np.ndarray, np.ndarray]:
    """``(hu, affine)`` on a grid of at most ``voxel_mm`` with everything but the body set
    to air (−1000 HU): the volume to extract the bone surface from."""
    v, a = downsample(hu, affine, voxel_mm)
    axial = int(np.argmax(np.abs(a[2, :3])))       # the index axis that runs most along S
    mask = body_mask(v, np.linalg.norm(a[:3, :3], axis=0), air_hu, axial_axis=axial)
    return np.where(mask, v, -1000.0).astype(np.float32), a
