"""The pictures a surgeon accepts or rejects a 2D/3D registration by, ready to show.

Per shot, at the result ``T_P_Pre``: the DRR in the shot's geometry (``drr_for_shot``, at
most ``REVIEW_PX`` on the longer side), and from it, beside the X-ray itself: the X-ray
with the DRR's edges drawn over it (:func:`drr_edges`, in ``EDGE_RGB``) and a checkerboard of X-ray and DRR (``checkerboard_arrays``). All three
are windowed inside the field of view (0 outside), with the C-arm monitor's polarity
(``bone_dark``) and through the one ``display`` transform (its crop scaled to the review
size), with the patient-direction labels of its edges (``engine.presentation``). The
thread that owns ``projector`` calls this (the registration's worker).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from engine.config import ImageTransform
from engine.presentation import present
from engine.registration_xray import drr_for_shot
from engine.registration_xray.overlay import unit_range, checkerboard_arrays, shot_line_integrals
from engine.xray_registration_events import XrayShotReview

REVIEW_PX = 512                 # longer side of the review images
EDGE_RGB = (230, 60, 200)       # magenta: not a side's blue or orange, nor an alarm's red, yellow, cyan
CHECKER_TILES = 8
EDGE_PERCENTILES = (88.0, 96.0)  # Canny's thresholds: these percentiles of the DRR's gradient inside the view


def _scaled_display(display: ImageTransform, s: float) -> ImageTransform:
    """The display transform for an image ``s`` times the shot's size (its crop scaled)."""
    if display.crop is None or s == 1.0:
        return display
    return dataclasses.replace(display, crop=tuple(int(round(c * s)) for c in display.crop))


def drr_edges(raw: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Bool (H, W): the DRR's strongest edges inside ``valid`` — Canny on the DRR blurred in
    proportion to its size, its thresholds the ``EDGE_PERCENTILES`` of its own gradient
    there (so a faint inlet view gets edges as a contrasty AP does), thickened to stay
    visible at panel size."""
    h, w = raw.shape
    k = max(h, w) / 256.0
    u8 = np.round(unit_range(cv2.GaussianBlur(np.asarray(raw, np.float64), (0, 0), max(1.0, 1.2 * k)), valid)
                  * 255).astype(np.uint8)
    gx, gy = cv2.Sobel(u8, cv2.CV_64F, 1, 0), cv2.Sobel(u8, cv2.CV_64F, 0, 1)
    inner = cv2.erode(valid.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0   # not the field of view's rim
    mag = np.hypot(gx, gy)[inner]
    lo, hi = np.percentile(mag, EDGE_PERCENTILES) if mag.size else (50.0, 100.0)
    edges = (cv2.Canny(u8, max(1.0, lo), max(2.0, hi), L2gradient=True) > 0) & inner
    thick = max(1, int(round(k)))
    if thick > 1:
        edges = cv2.dilate(edges.astype(np.uint8), np.ones((thick, thick), np.uint8)) > 0
    return edges


def _grey(x: np.ndarray, valid: np.ndarray, bone_dark: bool) -> np.ndarray:
    """uint8 of a [0, 1] bone-bright image, the monitor's polarity, 0 outside ``valid``."""
    g = 1.0 - x if bone_dark else x
    return np.where(valid, np.round(g * 255.0), 0).astype(np.uint8)


def review_shot(projector, shot, view, T_P_Pre, similarity: float, disagreement_mm, *, display: ImageTransform,
                bone_dark: bool, sdd_mm: float, step_mm: float = 1.0) -> XrayShotReview:
    """The :class:`XrayShotReview` of one ``XrayShot`` at ``T_P_Pre`` (RigidTransform)."""
    H, W = np.shape(shot.image)
    drr = drr_for_shot(projector, shot, T_P_Pre, max_px=min(REVIEW_PX, max(H, W)), step_mm=step_mm)
    h, w = drr.view.height, drr.view.width
    L, valid = shot_line_integrals(shot, w, h)
    grey = _grey(unit_range(L, valid), valid, bone_dark)
    edges = drr_edges(drr.raw, valid)
    rgb = np.repeat(grey[..., None], 3, axis=2)
    rgb[edges] = EDGE_RGB
    board = _grey(checkerboard_arrays(L, drr.raw, CHECKER_TILES, valid), valid, bone_dark)
    tf = _scaled_display(display, w / W)
    T_pre_source = T_P_Pre.inverse() @ shot.T_P_source
    p = present(grey, T_pre_source, drr.view.K, tf, sdd_mm)
    return XrayShotReview(shot.name, view, float(similarity), None if disagreement_mm is None else float(disagreement_mm),
                          p.shown, present(rgb, None, drr.view.K, tf, sdd_mm).shown,
                          present(board, None, drr.view.K, tf, sdd_mm).shown, p.labels)

