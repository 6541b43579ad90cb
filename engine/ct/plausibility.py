"""Is this a CT? The documented rules every loader applies to the samples it read.

Two tiers. Each failed rule raises ``CTLoadError(path, reason)`` with a one-line reason.

Always (no setting turns them off: nothing downstream can use such data):
- numeric real samples (integer or float; not RGB, complex or text);
- every sample finite (a NaN or infinity poisons every ray through it);
- voxel spacing along each axis within ``SPACING_MM`` (0.01 .. 50 mm): zero, negative
  and absurd spacings (metres read as mm, microns, a broken header) are geometry errors.

CT plausibility (on by default; ``ct.allow_non_ct: true`` in the config turns it off for
research data that is known not to be a clinical CT, e.g. a synthetic CT from MR, a
micro-CT crop, a water phantom). A volume is refused as "not a CT" when:
1. its DICOM Modality is given and is not ``CT`` (MR, PT, US, ...);
2. its samples are stored as 8-bit integers with no rescale: 256 levels cannot hold
   Hounsfield units (air -1000 .. cortical bone +2000); that is a photo or a label map;
3. every voxel has the same value;
4. a value lies outside ``HU_RANGE`` (-4096 .. 40000; the low end admits scanner padding
   such as -3024, the high end extended-scale metal);
5. every value is in [0, 1] (a mask or probability map), or the volume is non-negative
   integers <= 255 with at most 16 distinct values (a label map);
6. it holds no air: fewer than ``AIR_MIN_FRACTION`` (1 in 1000) of its voxels are at or
   below ``AIR_HU`` (-500 HU). A CT reconstructed over a body has air around it (and
   padding outside the reconstruction circle); MR, PET, photos, and a CT whose rescale
   intercept was lost (raw 0 .. 4095) have none;
7. some axis has fewer than ``MIN_SAMPLES`` (4) voxels: a 3-sample axis is the signature
   of an RGB image stored as a volume, and no DRR or bone surface can be built from it.

A real CT passes: int16 (or uint16 with a rescale intercept), air at -1000 around the
patient, any spacing and orientation. The built-in phantom passes. Rules 6 and 7 are the
ones a tightly cropped research volume may fail; that is what ``allow_non_ct`` is for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.ct.volume import CTLoadError

SPACING_MM = (0.01, 50.0)
HU_RANGE = (-4096.0, 40000.0)
AIR_HU = -500.0
AIR_MIN_FRACTION = 1e-3
MIN_SAMPLES = 4
LABEL_MAX_VALUES = 16
LABEL_MAX = 255
_SAMPLE = 1_000_000  # voxels inspected for the distinct-value count and the air fraction


@dataclass(frozen=True)
class Stored:
    """How the file stored the samples before any rescale: what rule 2 looks at."""

    dtype: np.dtype
    rescaled: bool = False        # a slope != 1 or an intercept != 0 was applied
    modality: str | None = None   # DICOM Modality, when the format has one


def check_samples_usable(path, data: np.ndarray) -> None:
    """The always-on sample rules: numeric real samples, all finite."""
    if data.dtype.kind not in "iuf":
        raise CTLoadError(path, f"not a CT: samples of type {data.dtype} are not numeric HU")
    if data.dtype.kind == "f" and not np.all(np.isfinite(data)):
        bad = int(np.count_nonzero(~np.isfinite(data)))
        raise CTLoadError(path, f"{bad} samples are NaN or infinite (a CT needs a finite value "
                                "in every voxel)")


def check_spacing(path, spacing) -> None:
    """The always-on geometry rule: each voxel size within ``SPACING_MM``."""
    lo, hi = SPACING_MM
    sp = np.asarray(spacing, dtype=np.float64)
    if not np.all(np.isfinite(sp)) or np.any(sp < lo) or np.any(sp > hi):
        shown = ", ".join(f"{s:.3g}" for s in sp)
        raise CTLoadError(path, f"implausible voxel spacing ({shown}) mm: each must lie within "
                                f"{lo:g}..{hi:g} mm (zero, negative or wrong units in the header?)")


def _sample(data: np.ndarray) -> np.ndarray:
    flat = data.reshape(-1)
    return flat[:: max(1, flat.size // _SAMPLE)]


def check_modality(path, modality: str | None, where: str = "") -> None:
    """Rule 1 alone (DICOM loaders call it on headers, before reading any pixels)."""
    if modality and modality.strip().upper() != "CT":
        at = f" ({where})" if where else ""
        raise CTLoadError(path, f"not a CT: Modality is {modality}{at}; ct.allow_non_ct: true "
                                "loads it anyway")


def check_plausible_ct(path, data: np.ndarray, stored: Stored) -> None:
    """The CT plausibility rules 1-7 above (call after ``check_samples_usable``)."""
    check_modality(path, stored.modality)
    if stored.dtype.itemsize == 1 and stored.dtype.kind in "iu" and not stored.rescaled:
        raise CTLoadError(path, f"not a CT: 8-bit samples ({stored.dtype}) with no rescale "
                                "cannot hold Hounsfield units (a photo or a label map?)")
    lo, hi = float(data.min()), float(data.max())
    if lo == hi:
        raise CTLoadError(path, f"not a CT: every voxel has the same value ({lo:g})")
    if lo < HU_RANGE[0] or hi > HU_RANGE[1]:
        raise CTLoadError(path, f"not a CT: values {lo:g}..{hi:g} lie outside the plausible "
                                f"HU range {HU_RANGE[0]:g}..{HU_RANGE[1]:g}")
    if lo >= 0.0 and hi <= 1.0:
        raise CTLoadError(path, "not a CT: all values in [0, 1] (a mask or probability map?)")
    sample = _sample(data)
    if lo >= 0.0 and hi <= LABEL_MAX and np.array_equal(sample, np.round(sample)):
        n = np.unique(sample).size
        if n <= LABEL_MAX_VALUES:
            raise CTLoadError(path, f"not a CT: {n} distinct non-negative integer values "
                                    "(a label map?)")
    air = float(np.count_nonzero(sample <= AIR_HU)) / sample.size
    if air < AIR_MIN_FRACTION:
        raise CTLoadError(path, f"not a CT: no air (only {air:.2%} of voxels at or below "
                                f"{AIR_HU:g} HU; values {lo:g}..{hi:g}); MR, PET, a photo, or "
                                "a lost rescale intercept? (ct.allow_non_ct: true loads it anyway)")
    if min(data.shape) < MIN_SAMPLES:
        raise CTLoadError(path, f"not a CT: shape {data.shape} has fewer than {MIN_SAMPLES} "
                                "voxels along an axis (an RGB image stored as a volume?)")


def check_ct(path, data: np.ndarray, stored: Stored, allow_non_ct: bool = False) -> None:
    """All sample rules for a loader: the always-on ones, then plausibility unless allowed."""
    check_samples_usable(path, data)
    if not allow_non_ct:
        check_plausible_ct(path, data, stored)
