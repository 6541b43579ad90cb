"""The CT's bone mask for screw assessment: threshold, largest components, SI joint closed, holes filled.

Everything is in millimetres with the CT's own (possibly anisotropic) voxel spacing. The
mask is returned on a crop of the CT around the kept bone (``offset`` is the crop's first
voxel in the CT grid), padded by ``margin_mm`` so that the distance map has room outside
the bone. Bone cut by the CT's field of view stays cut: the crop never reaches beyond it,
and nothing beyond the CT counts as a surface. Any thread may call this (single-threaded;
~3 s for a 512x512x300 pelvis CT).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage as ndi


class AssessmentError(ValueError):
    """A CT or a trajectory that cannot be assessed; ``reason`` says why in one line."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason)


@dataclass(frozen=True)
class MaskParams:
    """What decides the bone mask (and so the cache key); see ``AssessmentConfig``."""

    bone_hu: float = 150.0
    component_fraction: float = 0.05
    closing_mm: float = 2.0
    slice_fill_max_mm2: float = 25.0

    @classmethod
    def from_config(cls, a) -> "MaskParams":
        return cls(float(a.bone_hu), float(a.component_fraction), float(a.closing_mm),
                   float(a.slice_fill_max_mm2))

    def key(self) -> dict:
        return {k: float(v) for k, v in asdict(self).items()}


@dataclass(frozen=True, eq=False)
class BoneMask:
    """``mask[i, j, k]`` of the crop; crop voxel (0, 0, 0) is CT voxel ``offset``."""

    mask: np.ndarray
    offset: tuple[int, int, int]
    components: int                  # connected components kept


def ball(radius_mm: float, spacing) -> np.ndarray:
    """Structuring element: voxel offsets within ``radius_mm`` (mm, anisotropic spacing)."""
    sp = np.asarray(spacing, np.float64)
    n = np.floor(radius_mm / sp + 1e-9).astype(int)
    a, b, c = np.ogrid[-n[0]:n[0] + 1, -n[1]:n[1] + 1, -n[2]:n[2] + 1]
    return (a * sp[0]) ** 2 + (b * sp[1]) ** 2 + (c * sp[2]) ** 2 <= radius_mm ** 2 + 1e-9


def close_mm(mask: np.ndarray, radius_mm: float, spacing) -> np.ndarray:
    """Morphological closing with a ball of ``radius_mm`` (mm): gaps narrower than twice it shut.

    Beyond the array counts as bone for the erosion, so bone cut by the field of view is
    not eaten from its cut face.
    """
    if radius_mm <= 0:
        return mask
    el = ball(radius_mm, spacing)
    if el.sum() <= 1:
        return mask
    return ndi.binary_erosion(ndi.binary_dilation(mask, el), el, border_value=1)


def fill_holes_3d(mask: np.ndarray) -> np.ndarray:
    """Fill every background region not connected (6-connected) to the array's border."""
    lab, n = ndi.label(~mask)
    if n == 0:
        return mask
    border = np.zeros(n + 1, bool)
    for ax in range(3):
        for idx in (0, -1):
            border[np.unique(np.take(lab, idx, axis=ax))] = True
    border[0] = True                  # label 0 is the bone itself
    return mask | ~border[lab]


def fill_holes_per_slice(mask: np.ndarray, slice_axis: int, max_area_mm2: float,
                         pixel_area_mm2: float) -> np.ndarray:
    """Fill holes enclosed within single slices (4-connected in the slice) up to ``max_area_mm2``.

    Large enclosed regions (the sacral canal, the pelvic cavity inside the ring) stay open.
    """
    if max_area_mm2 <= 0:
        return mask
    out = mask.copy()
    max_px = max_area_mm2 / pixel_area_mm2
    for k in range(mask.shape[slice_axis]):
        sl = np.take(mask, k, axis=slice_axis)
        lab, n = ndi.label(~sl)
        if n < 2:
            continue
        fill = np.bincount(lab.ravel(), minlength=n + 1) <= max_px
        fill[0] = False
        for edge in (lab[0], lab[-1], lab[:, 0], lab[:, -1]):
            fill[edge] = False
        if fill.any():
            idx = [slice(None)] * 3
            idx[slice_axis] = k
            out[tuple(idx)] |= fill[lab]
    return out


def axial_axis(volume) -> int:
    """The voxel axis nearest the patient's superior-inferior axis (the slice axis of a CT)."""
    return int(np.argmax(np.abs(volume.direction[2])))


def _kept_components(hu: np.ndarray, params: MaskParams):
    """(mask of the kept components, count, lo, hi): lo/hi bound them in the CT's grid."""
    bone = hu >= params.bone_hu
    span = [np.flatnonzero(bone.any(axis=tuple(b for b in range(3) if b != a))) for a in range(3)]
    if len(span[0]) == 0:
        raise AssessmentError(f"no bone in the CT: no voxel at or above {params.bone_hu:g} HU")
    base = [int(s[0]) for s in span]
    # labelling the thresholded box only: ~10x faster than the whole, mostly empty, CT
    box = bone[tuple(slice(s[0], s[-1] + 1) for s in span)]
    lab, n = ndi.label(box, structure=np.ones((3, 3, 3), bool))
    sizes = np.bincount(lab.ravel(), minlength=n + 1)
    sizes[0] = 0
    keep = sizes >= params.component_fraction * sizes.max()
    keep[0] = False
    boxes = ndi.find_objects(lab)
    kept = [boxes[i - 1] for i in np.flatnonzero(keep)]
    lo = [base[a] + min(b[a].start for b in kept) for a in range(3)]
    hi = [base[a] + max(b[a].stop for b in kept) for a in range(3)]
    return keep[lab], base, int(keep.sum()), lo, hi


def bone_mask(volume, params: MaskParams, margin_mm: float) -> BoneMask:
    """The bone mask of ``volume`` on a crop padded by ``margin_mm`` around the kept bone.

    Steps (DESIGN.md, "assess"): HU >= ``bone_hu``; 26-connected components of at least
    ``component_fraction`` of the largest; a ball closing of ``closing_mm`` (the SI joint);
    holes filled per axial slice (up to ``slice_fill_max_mm2``) and in 3D.
    """
    sp = volume.spacing
    kept, base, count, lo, hi = _kept_components(volume.hu, params)
    pad = np.ceil((margin_mm + params.closing_mm) / sp).astype(int) + 1
    lo = [max(0, int(a - p)) for a, p in zip(lo, pad)]
    hi = [min(int(n), int(b + p)) for b, p, n in zip(hi, pad, volume.shape)]
    mask = np.zeros([b - a for a, b in zip(lo, hi)], bool)
    # the kept bone (on the threshold's box, from ``base``) placed into the padded crop
    both = [(max(a, b0), min(h, b0 + n)) for a, h, b0, n in zip(lo, hi, base, kept.shape)]
    mask[tuple(slice(p - a, q - a) for (p, q), a in zip(both, lo))] = \
        kept[tuple(slice(p - b0, q - b0) for (p, q), b0 in zip(both, base))]
    del kept
    mask = close_mm(mask, params.closing_mm, sp)
    ax = axial_axis(volume)
    inplane = [sp[a] for a in range(3) if a != ax]
    mask = fill_holes_per_slice(mask, ax, params.slice_fill_max_mm2, float(inplane[0] * inplane[1]))
    mask = fill_holes_3d(mask)
    return BoneMask(mask, tuple(lo), count)
