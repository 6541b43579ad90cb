"""Broken DICOM CT series (a folder): truncation, lying headers, gaps, mixed series, non-CT.

(DICOM *X-ray* inputs with missing geometry tags belong to the X-ray module's cases.)
"""

from __future__ import annotations

import numpy as np

from . import case
from .cases_ct_nifti import DECLARES, drr
from .fixtures import ct_hu, dicom_slice, write_dicom_series


def _edit(path, **tags):
    """Rewrite one file with tags changed (None deletes the tag)."""
    import pydicom

    ds = pydicom.dcmread(path)
    for key, value in tags.items():
        if value is None:
            if key in ds:
                delattr(ds, key)
        else:
            setattr(ds, key, value)
    ds.save_as(path)


@case("ct-dicom", "one slice cut 200 bytes short", ("truncated",))
def dicom_truncated_slice(d):
    files = write_dicom_series(d / "ct")
    files[7].write_bytes(files[7].read_bytes()[:-200])
    return drr("ct")


@case("ct-dicom", "one slice cut right after its header (pixel data gone)", ("truncated", "pixel data"))
def dicom_slice_header_only(d):
    files = write_dicom_series(d / "ct")
    blob = files[3].read_bytes()
    files[3].write_bytes(blob[: blob.index(b"\xe0\x7f\x10\x00") + 12])
    return drr("ct")


@case("ct-dicom", "Rows/Columns say 60000 x 60000 over a 48 x 40 pixel payload", DECLARES)
def dicom_huge_declared(d):
    files = write_dicom_series(d / "ct")
    for f in files:
        _edit(f, Rows=60000, Columns=60000)
    return drr("ct")


@case("ct-dicom", "a slice missing from the middle", ("spacing", "missing slice"))
def dicom_missing_slice(d):
    files = write_dicom_series(d / "ct")
    positions = sorted(files, key=lambda f: float(__import__("pydicom").dcmread(f).ImagePositionPatient[2]))
    positions[10].unlink()
    return drr("ct")


@case("ct-dicom", "a slice duplicated (same position twice)", ("duplicate",))
def dicom_duplicate_slice(d):
    import pydicom

    files = write_dicom_series(d / "ct")
    ds = pydicom.dcmread(files[0])
    dicom_slice(d / "ct" / "dup", ds.pixel_array.T, [float(x) for x in ds.ImagePositionPatient],
                str(ds.SeriesInstanceUID))
    return drr("ct")


@case("ct-dicom", "two series in one folder", ("2 dicom series",))
def dicom_two_series(d):
    write_dicom_series(d / "ct", seed=1)
    write_dicom_series(d / "ct", seed=2)
    return drr("ct")


@case("ct-dicom", "an MR series (Modality MR, values 0..4000, no rescale)", ("modality is mr",))
def dicom_mr(d):
    raw = np.random.default_rng(0).gamma(2.0, 400.0, (48, 40, 20)).clip(0, 4000)
    write_dicom_series(d / "ct", raw=raw, modality="MR", intercept=None)
    return drr("ct")


@case("ct-dicom", "a PET series (Modality PT)", ("modality is pt",))
def dicom_pet(d):
    write_dicom_series(d / "ct", modality="PT")
    return drr("ct")


@case("ct-dicom", "Modality CT but no rescale intercept: raw 0..4095 as HU", ("no air",))
def dicom_ct_without_intercept(d):
    write_dicom_series(d / "ct", intercept=None)
    return drr("ct")


@case("ct-dicom", "a single slice", ("one slice",))
def dicom_one_slice(d):
    write_dicom_series(d / "ct", hu=ct_hu()[:, :, :1])
    return drr("ct")


@case("ct-dicom", "only 3 slices", ("fewer than",))
def dicom_three_slices(d):
    write_dicom_series(d / "ct", hu=ct_hu()[:, :, :3])
    return drr("ct")


@case("ct-dicom", "PixelData removed from one slice", ("pixel data",))
def dicom_no_pixel_data(d):
    files = write_dicom_series(d / "ct")
    _edit(files[4], PixelData=None)
    return drr("ct")


@case("ct-dicom", "ImagePositionPatient missing from one slice", ("imagepositionpatient",))
def dicom_no_position(d):
    files = write_dicom_series(d / "ct")
    _edit(files[2], ImagePositionPatient=None)
    return drr("ct")


@case("ct-dicom", "PixelSpacing missing", ("pixelspacing",))
def dicom_no_pixel_spacing(d):
    for f in write_dicom_series(d / "ct"):
        _edit(f, PixelSpacing=None)
    return drr("ct")


@case("ct-dicom", "PixelSpacing 0 \\ 0", ("pixelspacing", "spacing"))
def dicom_zero_pixel_spacing(d):
    write_dicom_series(d / "ct", spacing=(0.0, 0.0))
    return drr("ct")


@case("ct-dicom", "negative PixelSpacing", ("pixelspacing", "spacing"))
def dicom_negative_pixel_spacing(d):
    write_dicom_series(d / "ct", spacing=(-0.8, 0.8))
    return drr("ct")


@case("ct-dicom", "PixelSpacing 'nan'", ("pixelspacing", "finite", "corrupt"))
def dicom_nan_pixel_spacing(d):
    files = write_dicom_series(d / "ct")
    for f in files:
        _edit(f, PixelSpacing=["nan", "0.8"])
    return drr("ct")


@case("ct-dicom", "slices 1 m apart (absurd spacing)", ("spacing",))
def dicom_absurd_slice_spacing(d):
    import pydicom

    files = write_dicom_series(d / "ct")
    for f in files:
        ds = pydicom.dcmread(f)
        z = float(ds.ImagePositionPatient[2])
        _edit(f, ImagePositionPatient=[ds.ImagePositionPatient[0], ds.ImagePositionPatient[1],
                                       f"{(z - 100.0) * 400.0:.2f}"])
    return drr("ct")


@case("ct-dicom", "gantry tilt: slices slide along y", ("shear", "gantry"))
def dicom_gantry_tilt(d):
    import pydicom

    for f in write_dicom_series(d / "ct"):
        ds = pydicom.dcmread(f)
        x, y, z = (float(v) for v in ds.ImagePositionPatient)
        _edit(f, ImagePositionPatient=[f"{x:.4f}", f"{y + 0.3 * (z - 100.0):.4f}", f"{z:.4f}"])
    return drr("ct")


@case("ct-dicom", "one slice with a different orientation", ("orientation",))
def dicom_mixed_orientation(d):
    files = write_dicom_series(d / "ct")
    _edit(files[5], ImageOrientationPatient=["0", "1", "0", "1", "0", "0"])
    return drr("ct")


@case("ct-dicom", "ImageOrientationPatient not orthonormal", ("orthonormal",))
def dicom_iop_not_orthonormal(d):
    for f in write_dicom_series(d / "ct"):
        _edit(f, ImageOrientationPatient=["1", "0", "0", "0.5", "1", "0"])
    return drr("ct")


@case("ct-dicom", "one slice of a different size", ("pixel shape",))
def dicom_mixed_shapes(d):
    import pydicom

    files = write_dicom_series(d / "ct")
    ds = pydicom.dcmread(files[6])
    dicom_slice(files[6], np.full((24, 40), 1024), [float(x) for x in ds.ImagePositionPatient],
                str(ds.SeriesInstanceUID))
    return drr("ct")


@case("ct-dicom", "a multi-frame (enhanced) file", ("multi-frame",))
def dicom_multiframe(d):
    files = write_dicom_series(d / "ct")
    _edit(files[0], NumberOfFrames="4")
    return drr("ct")


@case("ct-dicom", "colour pixels (SamplesPerPixel 3)", ("colour",))
def dicom_colour(d):
    files = write_dicom_series(d / "ct")
    _edit(files[0], SamplesPerPixel=3, PhotometricInterpretation="RGB")
    return drr("ct")


@case("ct-dicom", "a file with the DICM preamble followed by garbage", ("corrupt", "truncated"))
def dicom_garbage_after_preamble(d):
    write_dicom_series(d / "ct")
    (d / "ct" / "junk").write_bytes(b"\0" * 128 + b"DICM" + np.random.default_rng(0).bytes(600))
    return drr("ct")


@case("ct-dicom", "a file without SeriesInstanceUID", ("seriesinstanceuid",))
def dicom_no_series_uid(d):
    files = write_dicom_series(d / "ct")
    _edit(files[1], SeriesInstanceUID=None)
    return drr("ct")


@case("ct-dicom", "an empty folder", ("no dicom",))
def dicom_empty_folder(d):
    (d / "ct").mkdir()
    return drr("ct")


@case("ct-dicom", "a folder of text files", ("no dicom",))
def dicom_text_only(d):
    (d / "ct").mkdir()
    for n in range(3):
        (d / "ct" / f"note{n}.txt").write_text("exported by hand\n")
    return drr("ct")
