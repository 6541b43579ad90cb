"""Broken NIfTI files: truncated, corrupt, lying headers, wrong dimensionality, bad geometry."""

from __future__ import annotations

import gzip
import struct
from pathlib import Path

import numpy as np

from . import case
from .fixtures import VIEW, ct_hu, lps_affine, write_ct_nifti, write_nifti

NIFTI_WORDS = ("nifti", "truncated", "corrupt", "unreadable")
DECLARES = ("declares",)


def drr(ct: str) -> list[str]:
    return ["drr", "--ct", ct, "--view", VIEW, "--out", "out.png", "--raw", "out.npy"]


def _patch(path: Path, offset: int, fmt: str, *values) -> None:
    """Overwrite header bytes of an uncompressed .nii in place."""
    blob = bytearray(path.read_bytes())
    blob[offset: offset + struct.calcsize(fmt)] = struct.pack(fmt, *values)
    path.write_bytes(bytes(blob))


def _raw_ct(d: Path, name="ct.nii") -> Path:
    return write_ct_nifti(d / name)


@case("ct-nifti", "gzip stream cut in half", NIFTI_WORDS + DECLARES)
def nifti_gz_truncated(d):
    blob = write_ct_nifti(d / "full.nii.gz").read_bytes()
    (d / "full.nii.gz").unlink()
    (d / "ct.nii.gz").write_bytes(blob[: len(blob) // 2])
    return drr("ct.nii.gz")


@case("ct-nifti", "uncompressed file missing its last 100 bytes of voxels", DECLARES)
def nifti_raw_truncated(d):
    p = _raw_ct(d)
    p.write_bytes(p.read_bytes()[:-100])
    return drr("ct.nii")


@case("ct-nifti", "the 352-byte header alone, no voxel data", DECLARES)
def nifti_header_only(d):
    p = _raw_ct(d)
    p.write_bytes(p.read_bytes()[:352])
    return drr("ct.nii")


@case("ct-nifti", "header declares 30000^3 int16 voxels in a tiny .nii (54 TB)", DECLARES)
def nifti_huge_declared_raw(d):
    p = _raw_ct(d)
    _patch(p, 40, "<4h", 3, 30000, 30000, 30000)
    return drr("ct.nii")


@case("ct-nifti", "header declares 30000^3 voxels in a tiny .nii.gz (beyond deflate's ratio)", DECLARES)
def nifti_huge_declared_gz(d):
    p = _raw_ct(d)
    _patch(p, 40, "<4h", 3, 30000, 30000, 30000)
    (d / "ct.nii.gz").write_bytes(gzip.compress(p.read_bytes()))
    p.unlink()
    return drr("ct.nii.gz")


@case("ct-nifti", ".nii.gz whose header declares 4x the voxels its stream holds", DECLARES)
def nifti_gz_declares_more(d):
    p = _raw_ct(d)
    _patch(p, 40, "<4h", 3, 96, 80, 20)             # 48 x 40 x 20 written
    (d / "ct.nii.gz").write_bytes(gzip.compress(p.read_bytes()))
    p.unlink()
    return drr("ct.nii.gz")


@case("ct-nifti", "vox_offset points 1 GB past the end of the file", ("past the end", "declares"))
def nifti_offset_beyond_file(d):
    p = _raw_ct(d)
    _patch(p, 108, "<f", 1e9)
    return drr("ct.nii")


@case("ct-nifti", "random bytes named .nii", NIFTI_WORDS)
def nifti_random_bytes(d):
    (d / "ct.nii").write_bytes(np.random.default_rng(1).bytes(4000))
    return drr("ct.nii")


@case("ct-nifti", "gzip of random bytes named .nii.gz", NIFTI_WORDS)
def nifti_gz_random_payload(d):
    (d / "ct.nii.gz").write_bytes(gzip.compress(np.random.default_rng(2).bytes(4000)))
    return drr("ct.nii.gz")


@case("ct-nifti", "not gzip at all but named .nii.gz", NIFTI_WORDS)
def nifti_gz_not_gzip(d):
    (d / "ct.nii.gz").write_bytes(b"\x1f\x8b\x08garbage" * 40)
    return drr("ct.nii.gz")


@case("ct-nifti", "magic 'n+1' replaced", NIFTI_WORDS)
def nifti_bad_magic(d):
    p = _raw_ct(d)
    _patch(p, 344, "<4s", b"xyz\0")
    return drr("ct.nii")


@case("ct-nifti", "sizeof_hdr field corrupt (not 348)", NIFTI_WORDS)
def nifti_bad_sizeof_hdr(d):
    p = _raw_ct(d)
    _patch(p, 0, "<i", 12345)
    return drr("ct.nii")


@case("ct-nifti", "a negative dimension in the header", ("negative", "nifti", "corrupt"))
def nifti_negative_dim(d):
    p = _raw_ct(d)
    _patch(p, 42, "<h", -48)
    return drr("ct.nii")


@case("ct-nifti", "a zero dimension (empty volume)", ("empty", "dimensionality", "corrupt", "nifti"))
def nifti_zero_dim(d):
    p = _raw_ct(d)
    _patch(p, 46, "<h", 0)
    return drr("ct.nii")


@case("ct-nifti", "a single 2D slice", ("dimensionality",))
def nifti_2d(d):
    write_nifti(d / "ct.nii.gz", ct_hu()[:, :, 5])
    return drr("ct.nii.gz")


@case("ct-nifti", "a 4D series of 3 volumes", ("dimensionality",))
def nifti_4d(d):
    write_nifti(d / "ct.nii.gz", np.stack([ct_hu(seed=s) for s in range(3)], axis=-1))
    return drr("ct.nii.gz")


@case("ct-nifti", "a 5D array with two non-singleton extra axes", ("dimensionality",))
def nifti_5d(d):
    write_nifti(d / "ct.nii.gz", np.zeros((8, 8, 8, 2, 2), np.int16) - 1000)
    return drr("ct.nii.gz")


@case("ct-nifti", "RGB24 samples", ("not a ct", "rgb"))
def nifti_rgb(d):
    import nibabel as nib

    rgb = np.zeros((16, 16, 8), dtype=[("R", "u1"), ("G", "u1"), ("B", "u1")])
    nib.save(nib.Nifti1Image(rgb, np.eye(4)), str(d / "ct.nii"))
    return drr("ct.nii")


@case("ct-nifti", "complex64 samples", ("not a ct", "complex"))
def nifti_complex(d):
    write_nifti(d / "ct.nii", (ct_hu().astype(np.float32) * (1 + 1j)).astype(np.complex64))
    return drr("ct.nii")


@case("ct-nifti", "zero voxel spacing along k (sform column of zeros)", ("spacing",))
def nifti_zero_spacing(d):
    p = write_ct_nifti(d / "ct.nii")
    _patch(p, 320, "<f", 0.0)                      # srow_z[2]: the k axis has length 0
    return drr("ct.nii")


@case("ct-nifti", "negative pixdim in a qform-only header", ("spacing", "pixdim", "nifti", "corrupt"))
def nifti_negative_pixdim(d):
    p = write_ct_nifti(d / "ct.nii", qform_only=True)
    _patch(p, 80, "<f", -0.8)                      # pixdim[1]
    return drr("ct.nii")


@case("ct-nifti", "absurd spacing: 100 m voxels", ("spacing",))
def nifti_absurd_spacing(d):
    write_ct_nifti(d / "ct.nii.gz", affine_lps=lps_affine(spacing=(1e5, 1e5, 1e5)))
    return drr("ct.nii.gz")


@case("ct-nifti", "microscopic spacing: 1 micron voxels", ("spacing",))
def nifti_tiny_spacing(d):
    write_ct_nifti(d / "ct.nii.gz", affine_lps=lps_affine(spacing=(1e-3, 1e-3, 1e-3)))
    return drr("ct.nii.gz")


@case("ct-nifti", "NaN in the sform", ("geometry", "nan", "finite", "spacing"))
def nifti_nan_affine(d):
    p = write_ct_nifti(d / "ct.nii")
    _patch(p, 280, "<f", float("nan"))             # srow_x[0]
    return drr("ct.nii")


@case("ct-nifti", "sheared voxel grid (gantry tilt baked into the affine)", ("shear",))
def nifti_sheared(d):
    a = lps_affine()
    a[1, 2] = 0.9
    write_ct_nifti(d / "ct.nii.gz", affine_lps=a)
    return drr("ct.nii.gz")


@case("ct-nifti", "infinite scl_slope (nibabel would read it as no scaling)", ("scl_slope",))
def nifti_inf_slope(d):
    p = write_ct_nifti(d / "ct.nii")
    _patch(p, 112, "<f", float("inf"))
    return drr("ct.nii")


@case("ct-nifti", "an NRRD file named .nii", NIFTI_WORDS)
def nifti_is_nrrd(d):
    from .fixtures import write_nrrd

    write_nrrd(d / "x.nrrd", ct_hu())
    (d / "x.nrrd").rename(d / "ct.nii")
    return drr("ct.nii")


@case("ct-nifti", "an empty (0-byte) .nii.gz", ("empty",))
def nifti_empty_file(d):
    (d / "ct.nii.gz").write_bytes(b"")
    return drr("ct.nii.gz")


@case("ct-nifti", "a folder named ct.nii.gz (holding no DICOM)", ("no dicom",))
def nifti_is_a_folder(d):
    (d / "ct.nii.gz").mkdir()
    (d / "ct.nii.gz" / "readme.txt").write_text("not a CT\n")
    return drr("ct.nii.gz")


@case("ct-file", "the CT path does not exist", ("not found",))
def ct_missing(d):
    return drr("nowhere.nii.gz")


@case("ct-file", "an unknown file type (.mha)", ("unknown ct file type",))
def ct_unknown_extension(d):
    (d / "ct.mha").write_text("ObjectType = Image\n")
    return drr("ct.mha")


@case("ct-file", "a single DICOM file instead of its series folder", ("folder",))
def ct_single_dicom_file(d):
    (d / "IM0001.dcm").write_bytes(b"\0" * 128 + b"DICM" + b"\0" * 64)
    return drr("IM0001.dcm")
