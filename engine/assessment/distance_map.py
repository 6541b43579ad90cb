"""The signed distance map of a CT's bone (mm), built once per CT and mask settings.

``DistanceMap.sd`` (float32, a crop of the CT's grid) is the signed distance from each voxel
centre to the outer bone surface, positive in bone, clamped at ``-band_mm`` (everything
farther out, the crop's outside included, reads ``-band_mm``). The distance to the
cortical wall's inner face is ``sd - cortex_mm``: exact in the cancellous core (the inner
face is the outer surface eroded by a ball of the cortex thickness), a lower bound of the
breach depth outside it. Both sides come from scipy's exact Euclidean distance transform
with the voxel spacing (``distance_transform_edt(..., sampling=spacing)``), the inside and
the outside on two threads. ``feat`` keeps each bone voxel's nearest non-bone voxel for
sub-voxel exact sampling (``kernels``).
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage as ndi

from engine.assessment.mask import AssessmentError, MaskParams, bone_mask
from engine.assessment.kernels import signed_from_features, use_threads

log = logging.getLogger(__name__)

# Bump when the map's meaning or layout changes: cached maps of another version are rebuilt.
DISTANCE_MAP_VERSION = "dmap-2"
BAND_MM = 5.0             # how far outside the bone distances are kept (breach depth shown to here)


@dataclass(frozen=True, eq=False)
class DistanceMap:
    """Signed surface distance on a crop of a CT; ``affine`` maps crop voxels to LPS mm."""

    sd: np.ndarray                  # float32 [i, j, k] of the crop
    feat: np.ndarray                # int32, packed offset to the nearest non-bone voxel, or -1
    affine: np.ndarray              # 4x4 crop voxel (i, j, k, 1) -> LPS mm
    offset: tuple[int, int, int]    # crop voxel 0 in the CT's grid
    ct_shape: tuple[int, int, int]
    band_mm: float
    key: dict = field(default_factory=dict)   # what it was built from (cache key)
    build_s: float = 0.0            # seconds it took to build (0 when loaded)
    stages_s: dict = field(default_factory=dict)   # seconds per build stage (the bench reports them)

    def __post_init__(self):
        for a in (self.sd, self.feat):
            a.setflags(write=False)

    @property
    def spacing(self) -> np.ndarray:
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    def lps_to_crop(self) -> np.ndarray:
        """3x4 matrix: LPS mm -> continuous crop voxel index."""
        return np.ascontiguousarray(np.linalg.inv(self.affine)[:3])

    def ct_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The CT grid's first and last voxel centres in crop voxel coordinates."""
        lo = -np.asarray(self.offset, np.float64)
        return lo, lo + np.asarray(self.ct_shape, np.float64) - 1.0


def map_key(volume_hash: str, params: MaskParams, band_mm: float = BAND_MM) -> dict:
    """Everything a distance map depends on: the CT's content, the mask settings, the version."""
    return {"version": DISTANCE_MAP_VERSION, "ct_sha256": volume_hash, "band_mm": float(band_mm),
            **params.key()}


def _features(mask: np.ndarray, spacing, inside: bool) -> np.ndarray:
    """scipy's feature transform: nearest non-bone voxel (``inside``) or nearest bone voxel."""
    src = mask if inside else ~mask
    return ndi.distance_transform_edt(src, sampling=spacing, return_distances=False,
                                      return_indices=True)


def build_distance_map(volume, params: MaskParams, threads: int = 2, band_mm: float = BAND_MM,
                       key: dict | None = None) -> DistanceMap:
    """Build the map of ``volume``: a 512x512x300 pelvis CT takes ~6 s of CPU on its critical
    path on 2 cores (mask 2 s, the longer of the two EDTs 3.4 s; bench/assess_bench.py).

    Raises AssessmentError when the CT has no bone, or no surface (all bone).
    """
    t0 = time.perf_counter()
    bm = bone_mask(volume, params, margin_mm=band_mm)
    t1 = time.perf_counter()
    mask = bm.mask
    if mask.all():
        raise AssessmentError("the bone fills the whole CT: no bone surface to measure from")
    sp = volume.spacing
    if threads > 1:
        with ThreadPoolExecutor(max_workers=2, thread_name_prefix="distance-map") as pool:
            ft_in, ft_out = pool.map(lambda inside: _features(mask, sp, inside), (True, False))
    else:
        ft_in, ft_out = _features(mask, sp, True), _features(mask, sp, False)
    t2 = time.perf_counter()
    use_threads(threads)
    sd = np.empty(mask.shape, np.float32)
    feat = np.empty(mask.shape, np.int32)
    signed_from_features(mask, ft_in, ft_out, np.asarray(sp, np.float64), float(band_mm), sd, feat)
    del ft_in, ft_out
    affine = np.array(volume.affine, np.float64)
    affine[:3, 3] = volume.index_to_lps(bm.offset)
    t3 = time.perf_counter()
    dt = t3 - t0
    log.info("distance map: crop %s of %s, %d bone components, %.1f s", mask.shape, volume.shape,
             bm.components, dt)
    return DistanceMap(sd, feat, affine, bm.offset, volume.shape, float(band_mm),
                       key or map_key("", params, band_mm), dt,
                       {"mask": t1 - t0, "edt": t2 - t1, "signed": t3 - t2})
