"""Readable files whose samples are not a CT (engine/ct/plausibility.py, its rules 2-7), or
are not usable at all (NaN, infinity). Each is a NIfTI unless the name says otherwise."""

from __future__ import annotations

import numpy as np

from . import case
from .cases_ct_nifti import drr
from .fixtures import ct_hu, write_nifti, write_nrrd

NOT_CT = ("not a ct",)
RNG = np.random.default_rng


@case("ct-content", "float32 CT with a block of NaN voxels", ("nan",))
def content_nan_voxels(d):
    hu = ct_hu().astype(np.float32)
    hu[10:14, 10:14, 5:7] = np.nan
    write_nifti(d / "ct.nii.gz", hu)
    return drr("ct.nii.gz")


@case("ct-content", "float32 CT with one +inf voxel", ("infinite",))
def content_inf_voxel(d):
    hu = ct_hu().astype(np.float32)
    hu[3, 4, 5] = np.inf
    write_nifti(d / "ct.nii.gz", hu)
    return drr("ct.nii.gz")


@case("ct-content", "all-NaN float64 volume", ("nan",))
def content_all_nan(d):
    write_nifti(d / "ct.nii.gz", np.full((16, 16, 8), np.nan))
    return drr("ct.nii.gz")


@case("ct-content", "a photo: 50x50x3 uint8 of random values, no rescale", ("8-bit",))
def content_photo_uint8(d):
    write_nifti(d / "ct.nii", RNG(0).integers(0, 256, (50, 50, 3)).astype(np.uint8))
    return drr("ct.nii")


@case("ct-content", "a grey-level photo stack: 64x64x40 uint8, no rescale", ("8-bit",))
def content_uint8_stack(d):
    write_nifti(d / "ct.nii.gz", RNG(1).integers(0, 256, (64, 64, 40)).astype(np.uint8))
    return drr("ct.nii.gz")


@case("ct-content", "int8 samples with no rescale", ("8-bit",))
def content_int8(d):
    write_nifti(d / "ct.nii.gz", RNG(2).integers(-128, 128, (32, 32, 16)).astype(np.int8))
    return drr("ct.nii.gz")


@case("ct-content", "a photo as NRRD: uchar 50x50x3", ("8-bit",))
def content_photo_nrrd(d):
    write_nrrd(d / "ct.nrrd", RNG(3).integers(0, 256, (50, 50, 3)).astype(np.uint8))
    return drr("ct.nrrd")


@case("ct-content", "MR-like: uint16 0..4000, no negative values", ("no air",))
def content_mr_like(d):
    mr = RNG(4).gamma(2.0, 400.0, (48, 40, 20)).clip(0, 4000).astype(np.uint16)
    write_nifti(d / "ct.nii.gz", mr)
    return drr("ct.nii.gz")


@case("ct-content", "PET-like: float32 SUV 0..15", ("no air",))
def content_pet_like(d):
    write_nifti(d / "ct.nii.gz", RNG(5).gamma(1.5, 2.0, (32, 32, 20)).clip(0, 15).astype(np.float32))
    return drr("ct.nii.gz")


@case("ct-content", "a CT whose rescale intercept was lost (raw 0..4095 stored as HU)", ("no air",))
def content_lost_intercept(d):
    write_nifti(d / "ct.nii.gz", (ct_hu().astype(np.int32) + 1024).astype(np.int16))
    return drr("ct.nii.gz")


@case("ct-content", "a probability map: float32 in [0, 1]", ("mask",))
def content_probability_map(d):
    write_nifti(d / "ct.nii.gz", RNG(6).random((32, 32, 16)).astype(np.float32))
    return drr("ct.nii.gz")


@case("ct-content", "a label map: int16 values 0..5", ("label",))
def content_label_map(d):
    write_nifti(d / "ct.nii.gz", RNG(7).integers(0, 6, (32, 32, 16)).astype(np.int16))
    return drr("ct.nii.gz")


@case("ct-content", "every voxel -1000 (an empty scan)", ("same value",))
def content_constant(d):
    write_nifti(d / "ct.nii.gz", np.full((32, 32, 16), -1000, np.int16))
    return drr("ct.nii.gz")


@case("ct-content", "values up to 60000: not HU", ("hu range",))
def content_beyond_hu_range(d):
    hu = ct_hu().astype(np.float32)
    hu[0, 0, 0] = 60000.0
    write_nifti(d / "ct.nii.gz", hu)
    return drr("ct.nii.gz")


@case("ct-content", "values down to -30000: not HU", ("hu range",))
def content_below_hu_range(d):
    hu = ct_hu().astype(np.int16)
    hu[0, 0, 0] = -30000
    write_nifti(d / "ct.nii.gz", hu)
    return drr("ct.nii.gz")


@case("ct-content", "a CT-like int16 volume of only 3 slices", ("fewer than",))
def content_three_slices(d):
    write_nifti(d / "ct.nii.gz", ct_hu()[:, :, 8:11])
    return drr("ct.nii.gz")


@case("ct-content", "an int16 RGB photo stored as 3 channels of a volume, rescaled to look like HU",
      ("fewer than",))
def content_rgb_as_hu(d):
    rgb = RNG(8).integers(0, 256, (64, 48, 3)).astype(np.int16) * 8 - 1024
    write_nifti(d / "ct.nii.gz", rgb.astype(np.int16))
    return drr("ct.nii.gz")


@case("ct-content", "a real CT cropped to tissue and bone (no air): refused unless ct.allow_non_ct",
      ("allow_non_ct",))
def content_cropped_no_air(d):
    from .fixtures import write_ct_nifti

    write_ct_nifti(d / "ct.nii.gz", hu=ct_hu()[20:30, 15:25, :])
    return drr("ct.nii.gz")
