"""What an image panel and the 3D view are handed, computed here so the console only paints.

For a shot or a preview frame: the image as displayed (the one ``display`` transform —
the surgeon's flip/rotation habit — applied to the uint8 picture, never to geometry), the
patient-direction letters for its edges (``orientation.edge_labels``) and, for the 3D view,
the X-ray's frustum in the CT frame (source point and the detector's outer pixel edges).
Pure numpy; any thread.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping, Optional

import numpy as np

from engine.config import ImageTransform
from engine.events import ro
from engine.geometry import RigidTransform
from engine.imagetransform import apply_to_image
from engine.orientation import edge_labels

# the 3D view draws each X-ray's cone from near the patient (the isocentre is at ≈ 0.59 of the
# source-to-detector distance) to the detector: lines from the source across the scene clutter it
FRUSTUM_NEAR_FRACTION = 0.45
FRUSTUM_FAR_FRACTION = 0.8


def detector_corners(T_pre_source: RigidTransform, K, width: int, height: int, depth_mm: float) -> np.ndarray:
    """(4, 3) the image's outer pixel edges at ``depth_mm`` from the source, CT frame, in the
    order top-left, top-right, bottom-right, bottom-left (as seen from the source)."""
    uv = np.array([[-0.5, -0.5], [width - 0.5, -0.5], [width - 0.5, height - 0.5], [-0.5, height - 0.5]])
    rays = np.column_stack([uv, np.ones(4)]) @ np.linalg.inv(np.asarray(K, float)).T
    pts_src = rays * (depth_mm / rays[:, 2:3])
    return T_pre_source @ pts_src


@dataclass(frozen=True, eq=False)
class Frustum:
    """An X-ray's cone in CT LPS mm: ``source`` (3,), ``corners`` (4, 3) on the detector
    plane (top-left, top-right, bottom-right, bottom-left of the detector-frame image) and
    ``near`` / ``far`` (4, 3) the same edges at ``FRUSTUM_NEAR_FRACTION`` / ``_FAR_`` of the
    way: the 3D view draws the short cone near → far with the image on the far plane."""

    source: np.ndarray
    corners: np.ndarray
    near: np.ndarray
    far: np.ndarray


def frustum(T_pre_source: Optional[RigidTransform], K, width: int, height: int, sdd_mm: float) -> Optional[Frustum]:
    if T_pre_source is None:
        return None
    c = detector_corners(T_pre_source, K, width, height, sdd_mm)
    n = detector_corners(T_pre_source, K, width, height, sdd_mm * FRUSTUM_NEAR_FRACTION)
    f = detector_corners(T_pre_source, K, width, height, sdd_mm * FRUSTUM_FAR_FRACTION)
    return Frustum(ro(T_pre_source.t), ro(c), ro(n), ro(f))


@dataclass(frozen=True, eq=False)
class Presented:
    """``shown``: uint8 (H', W') as displayed; ``labels``: edge -> letters (None without a
    pose in the CT); ``frustum``: for the 3D view (None without a pose in the CT)."""

    shown: np.ndarray
    labels: Optional[Mapping[str, str]]
    frustum: Optional[Frustum]


def present(image_u8: np.ndarray, T_pre_source: Optional[RigidTransform], K, display: ImageTransform,
            sdd_mm: float) -> Presented:
    """The panel's picture, edge labels and frustum of a detector-frame uint8 image."""
    h, w = image_u8.shape[:2]
    shown = ro(apply_to_image(image_u8, display), np.uint8)
    labels = None
    if T_pre_source is not None:
        labels = MappingProxyType(edge_labels(T_pre_source, display, (h, w)))
    return Presented(shown, labels, frustum(T_pre_source, K, w, h, sdd_mm))


def reanchored(shots: Mapping, T_P_Pre: Optional[RigidTransform], display: ImageTransform, sdd_mm: float) -> dict:
    """A new registration (``T_P_Pre``; None: unknown) for recorded ``ShotEvent``s: shot id ->
    a copy of each anchored one (``T_P_source``) with its pose in the CT, edge labels and
    frustum following it, marked ``refreshed`` (not a new exposure); unanchored ones are left out."""
    from dataclasses import replace

    out = {}
    for sid, ev in shots.items():
        if ev.T_P_source is None:
            continue
        T_pre = T_P_Pre.inverse() @ RigidTransform(np.asarray(ev.T_P_source, float)) if T_P_Pre is not None else None
        p = present(ev.display, T_pre, ev.K, display, sdd_mm)
        out[sid] = replace(ev, T_pre_source=ro(T_pre.matrix) if T_pre is not None else None, shown=p.shown,
                           labels=p.labels, frustum=p.frustum, refreshed=True)
    return out
