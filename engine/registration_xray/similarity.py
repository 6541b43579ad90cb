"""Image similarity of a shot and a DRR, robust to gain, offset, the log and scatter.

A shot becomes a :class:`ShotLevel` per resolution: its line-integral image (``-ln I`` of
detector intensities, or the attenuation image as given), area-averaged to the level's
size with its own ``K`` (DESIGN.md scaling, per axis), blurred by a normalised
convolution inside the field of view, and the mask of pixels whose blur and gradients lie
wholly inside the field of view. Its values and gradients are stored zero-mean and unit
norm, so each DRR costs one blur, one Sobel pair and three dot products.

Similarity ``s = (1 - w) NCC + w GC`` in [-1, 1]: NCC, the normalised cross-correlation of
the two line-integral images (any gain, offset and ``-ln`` of an unknown ``I0`` leave it
unchanged); GC, the mean of the NCCs of the horizontal and vertical gradients (scatter and
soft tissue the CT lacks are smooth: gradients barely see them). Both inside the mask only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from engine.geometry import GeometryError

KINDS = ("intensity", "attenuation")


def line_integrals(image, kind: str, mask=None) -> tuple[np.ndarray, np.ndarray]:
    """(float64 line-integral image up to an affine map, valid mask) of a shot.

    ``kind`` "intensity": detector intensities, brighter = less attenuated, 0 outside the
    field of view (``-ln I``; pixels <= 0 are invalid); "attenuation": already a line
    integral (``-ln(I/I0)``, bone bright), used as is. ``mask``: True inside the field of
    view (None: every pixel for attenuation; the non-zero pixels for intensity).
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be 'intensity' or 'attenuation', not {kind!r}")
    a = np.asarray(image, dtype=np.float64)
    if a.ndim != 2 or a.size == 0:
        raise GeometryError(f"shot image must be a non-empty 2D array, got shape {a.shape}")
    valid = np.isfinite(a) if mask is None else (np.asarray(mask, bool) & np.isfinite(a))
    if kind == "intensity":
        valid &= a > 0
        out = np.zeros_like(a)
        out[valid] = -np.log(a[valid])
    else:
        out = np.where(valid, a, 0.0)
    return out, valid


def level_intrinsics(K, width: int, height: int, size_px: int) -> tuple[np.ndarray, int, int]:
    """(K', w', h') of the image resized so its longer side is ``size_px`` pixels: per
    axis ``f' = f s``, ``c' = (c + 0.5) s - 0.5`` with ``s`` the exact size ratio."""
    scale = min(1.0, size_px / max(width, height))
    w, h = max(1, int(round(width * scale))), max(1, int(round(height * scale)))
    sx, sy = w / width, h / height
    K = np.asarray(K, dtype=np.float64)
    out = np.array([[K[0, 0] * sx, K[0, 1] * sx, (K[0, 2] + 0.5) * sx - 0.5],
                    [0.0, K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5],
                    [0.0, 0.0, 1.0]])
    return out, w, h


# Dot products by einsum, not BLAS: OpenBLAS runs long vector dots on its own threads,
# which on two shared cores wait for each other far longer than the sum takes (measured:
# 1.3 ms per 16k-element dot under load, against ~10 µs in one thread).
def _dot(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.einsum("i,i->", a, b))


def _unit(v: np.ndarray) -> np.ndarray | None:
    v = v - v.mean()
    n = math.sqrt(_dot(v, v))
    return v / n if n > 1e-12 else None


def _ncc(unit: np.ndarray, d: np.ndarray) -> float:
    """NCC of a zero-mean unit vector and raw values ``d`` (``unit`` sums to 0, so
    ``unit · (d - mean d) = unit · d``); 0 for a constant ``d``."""
    ss, s = _dot(d, d), float(d.sum())
    var = ss - s * s / d.size
    if not var > 1e-12 * max(ss, 1e-300):
        return 0.0
    return _dot(unit, d) / math.sqrt(var)


def _blur(img: np.ndarray, sigma: float) -> np.ndarray:
    if sigma <= 0:
        return img
    return cv2.GaussianBlur(img, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)


def _gradients(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (cv2.Sobel(img, cv2.CV_64F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE),
            cv2.Sobel(img, cv2.CV_64F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE))


@dataclass(frozen=True, eq=False)
class ShotLevel:
    """One shot at one resolution: ``K``, ``width``, ``height`` of the level's image,
    ``image`` (blurred line integrals, for display), ``mask`` and the unit vectors."""

    K: np.ndarray
    width: int
    height: int
    image: np.ndarray
    mask: np.ndarray
    blur_px: float
    gradient_weight: float
    _values: np.ndarray
    _gx: np.ndarray
    _gy: np.ndarray
    _index: np.ndarray            # flat indices of the mask's pixels

    @property
    def pixels(self) -> int:
        return int(self._index.size)

    def similarity(self, drr: np.ndarray) -> float:
        """``s`` of a DRR rendered at this level's ``K`` and size (raw line integrals)."""
        d = _blur(np.asarray(drr, dtype=np.float64), self.blur_px)
        idx = self._index
        ncc = gc = 0.0
        w = self.gradient_weight
        if w < 1.0:
            ncc = _ncc(self._values, d.ravel()[idx])
        if w > 0.0:
            gx, gy = _gradients(d)
            gc = 0.5 * (_ncc(self._gx, gx.ravel()[idx]) + _ncc(self._gy, gy.ravel()[idx]))
        return (1.0 - w) * ncc + w * gc


def make_level(L: np.ndarray, valid: np.ndarray, K, size_px: int, blur_px: float,
               gradient_weight: float, min_pixels: int = 64) -> ShotLevel:
    """A :class:`ShotLevel` of a line-integral image ``L`` with mask ``valid`` (full size)."""
    H, W = L.shape
    K2, w, h = level_intrinsics(K, W, H, size_px)
    v = valid.astype(np.float64)
    if (w, h) != (W, H):
        num = cv2.resize(L * v, (w, h), interpolation=cv2.INTER_AREA)
        cover = cv2.resize(v, (w, h), interpolation=cv2.INTER_AREA)
    else:
        num, cover = L * v, v
    inside = cover > 0.999                    # pixels wholly inside the field of view
    mi = inside.astype(np.float64)
    img = np.where(inside, num / np.maximum(cover, 1e-12), 0.0)
    wsum = _blur(mi, blur_px)
    img = np.where(wsum > 1e-6, _blur(img * mi, blur_px) / np.maximum(wsum, 1e-6), 0.0)
    # the blur and the 3x3 Sobel must not reach outside the field of view
    r = int(math.ceil(2.0 * blur_px)) + 1
    mask = cv2.erode(inside.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8),
                     borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    if mask.sum() < min_pixels:
        raise GeometryError(f"field of view too small at {w}x{h} pixels "
                            f"({int(mask.sum())} usable pixels, need {min_pixels})")
    gx, gy = _gradients(img)
    vals, ux, uy = _unit(img[mask]), _unit(gx[mask]), _unit(gy[mask])
    if vals is None or ux is None or uy is None:
        raise GeometryError("the shot is blank inside its field of view")
    img = img.astype(np.float32)
    img.setflags(write=False)
    return ShotLevel(K2, w, h, img, mask, float(blur_px), float(gradient_weight), vals, ux, uy,
                     np.flatnonzero(mask))
