"""What the operator checks a registration with: the DRR at the result in each shot's
geometry, its edges, and a checkerboard of shot and DRR.

The console shows, beside each shot, the DRR at the registered ``T_P_Pre`` (same ``K``,
size and detector frame as the shot) with its bone edges drawn over the shot, or a
checkerboard of the two; the surgeon accepts or rejects. Any thread that owns the
projector may call these (one thread per projector, as for every render).
"""

from __future__ import annotations

import cv2
import numpy as np

from engine.drr.projector import DrrImage, Projector
from engine.drr.view import View
from engine.geometry import RigidTransform
from engine.registration_xray.similarity import level_intrinsics, line_integrals


def drr_for_shot(projector: Projector, shot, T_P_Pre: RigidTransform, *,
                 max_px: int | None = None, step_mm: float | None = None) -> DrrImage:
    """The DRR of ``shot`` (an ``XrayShot``) at ``T_P_Pre``: ``T_pre_source = inv(T_P_Pre) ·
    T_P_source``, the shot's ``K`` and size, or the same field of view with its longer side
    ``max_px`` (``DrrImage.view`` holds the ``K`` used). Raw line integrals, bone bright."""
    H, W = np.shape(shot.image)
    K, w, h = level_intrinsics(shot.K, W, H, max_px or max(W, H))
    view = View.create(K, w, h, T_P_Pre.inverse() @ shot.T_P_source)
    return projector.render(view, step_mm=step_mm)


def unit_range(img: np.ndarray, mask=None) -> np.ndarray:
    """``img`` windowed to [0, 1] between its 1st and 99th percentile (inside ``mask``)."""
    a = np.asarray(img, np.float64)
    sel = a[mask] if mask is not None and np.any(mask) else a.ravel()
    lo, hi = np.percentile(sel, (1, 99)) if sel.size else (0.0, 1.0)
    return np.clip((a - lo) / (hi - lo if hi > lo else 1.0), 0.0, 1.0)


def edge_overlay(raw: np.ndarray, low: float = 0.08, high: float = 0.2,
                 blur_px: float = 1.0) -> np.ndarray:
    """Bool (H, W): the edges (Canny, thresholds as fractions of the range) of a DRR's
    line integrals, to draw over the shot."""
    g = unit_range(raw)
    if blur_px > 0:
        g = cv2.GaussianBlur(g, (0, 0), blur_px)
    u8 = np.round(g * 255).astype(np.uint8)
    return cv2.Canny(u8, int(low * 255), int(high * 255), L2gradient=True) > 0


def shot_line_integrals(shot, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(line integrals, field-of-view mask) of an ``XrayShot`` area-resized to
    ``width`` x ``height`` (e.g. a DRR's from :func:`drr_for_shot`); bone bright."""
    L, valid = line_integrals(shot.image, shot.kind, shot.mask)
    if L.shape != (height, width):
        v = valid.astype(np.float64)
        num = cv2.resize(L * v, (width, height), interpolation=cv2.INTER_AREA)
        cover = cv2.resize(v, (width, height), interpolation=cv2.INTER_AREA)
        valid = cover > 0.5
        L = np.where(valid, num / np.maximum(cover, 1e-12), 0.0)
    return L, valid


def checkerboard(shot, drr: DrrImage, tiles: int = 8) -> np.ndarray:
    """float32 (H, W) in [0, 1] at the DRR's size, bone bright, 0 outside the field of
    view: alternating squares of the shot and the DRR, each windowed to its own 1st-99th
    percentile inside the field of view. Edges that run on across the squares: aligned."""
    L, valid = shot_line_integrals(shot, drr.view.width, drr.view.height)
    return checkerboard_arrays(L, drr.raw, tiles, valid)


def checkerboard_arrays(a: np.ndarray, b: np.ndarray, tiles: int = 8, mask=None) -> np.ndarray:
    """:func:`checkerboard` of two same-size images (top-left square from ``a``)."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        raise ValueError(f"shot {a.shape} and DRR {b.shape} differ in size")
    H, W = a.shape
    n = max(1, int(tiles))
    yy, xx = np.mgrid[0:H, 0:W]
    board = ((yy * n // H) + (xx * n // W)) % 2 == 0
    out = np.where(board, unit_range(a, mask), unit_range(b, mask))
    if mask is not None:
        out = np.where(mask, out, 0.0)
    return out.astype(np.float32)
