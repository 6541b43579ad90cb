"""Image flips, 90° rotations, crops and scaling — for images and for pixel coordinates alike.

Used twice (DESIGN.md, "X-ray images into the detector frame"): each X-ray source's
``image_to_detector`` step (applied before any geometry) and the single ``display``
transform (applied alike to DRRs, shots and overlays, never to geometry).
Order: crop, then flips, then rotation (counter-clockwise as displayed), then scale.
Pixels are ``(u, v) = (column, row)``, the centre of the top-left pixel at (0, 0).
"""

from __future__ import annotations

import numpy as np

from engine.config import ImageTransform


def output_shape(tf: ImageTransform, shape: tuple[int, int]) -> tuple[int, int]:
    """(height, width) after ``tf`` for an input of ``shape`` (height, width)."""
    h, w = shape[:2]
    if tf.crop is not None:
        x, y, cw, ch = tf.crop
        w, h = max(0, min(cw, w - x)), max(0, min(ch, h - y))
    if tf.rotate_deg in (90, 270):
        h, w = w, h
    return int(round(h * tf.scale)), int(round(w * tf.scale))


def apply_to_image(img: np.ndarray, tf: ImageTransform) -> np.ndarray:
    """Apply ``tf`` to an (H, W) or (H, W, C) image; returns a new contiguous array."""
    a = np.asarray(img)
    if tf.crop is not None:
        x, y, cw, ch = tf.crop
        if x >= a.shape[1] or y >= a.shape[0]:
            raise ValueError(f"crop {tf.crop} lies outside the {a.shape[1]}x{a.shape[0]} image")
        a = a[y:y + ch, x:x + cw]
    if tf.flip_horizontal:
        a = a[:, ::-1]
    if tf.flip_vertical:
        a = a[::-1, :]
    if tf.rotate_deg:
        a = np.rot90(a, k=tf.rotate_deg // 90)
    if tf.scale != 1.0:
        import cv2

        h, w = output_shape(ImageTransform(scale=tf.scale), a.shape[:2])
        interp = cv2.INTER_AREA if tf.scale < 1 else cv2.INTER_LINEAR
        a = cv2.resize(np.ascontiguousarray(a), (w, h), interpolation=interp)
    return np.ascontiguousarray(a)


def apply_to_points(uv, tf: ImageTransform, shape: tuple[int, int]) -> np.ndarray:
    """Map pixel coordinates (N, 2) of an input image of ``shape`` (height, width) through ``tf``."""
    p = np.array(uv, dtype=np.float64, ndmin=2).copy()
    h, w = shape[:2]
    if tf.crop is not None:
        x, y, cw, ch = tf.crop
        p -= [x, y]
        w, h = min(cw, w - x), min(ch, h - y)
    if tf.flip_horizontal:
        p[:, 0] = (w - 1) - p[:, 0]
    if tf.flip_vertical:
        p[:, 1] = (h - 1) - p[:, 1]
    for _ in range(tf.rotate_deg // 90):
        # np.rot90 (counter-clockwise): input (u, v) lands at (v, W - 1 - u)
        p = np.column_stack([p[:, 1], (w - 1) - p[:, 0]])
        h, w = w, h
    if tf.scale != 1.0:
        p = (p + 0.5) * tf.scale - 0.5
    return p
