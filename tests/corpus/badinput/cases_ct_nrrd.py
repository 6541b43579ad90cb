"""Broken NRRD files: truncated, lying sizes, bad header fields, geometry, detached data."""

from __future__ import annotations

import bz2
import gzip

import numpy as np

from . import case
from .cases_ct_nifti import DECLARES, drr
from .fixtures import SPACING, ct_hu, write_nrrd

NRRD_WORDS = ("nrrd", "unreadable", "corrupt")


def _ct(d, name="ct.nrrd", **header):
    return write_nrrd(d / name, ct_hu(), **header)


def _split(path):
    """(header bytes including the blank line, data bytes) of an attached NRRD."""
    blob = path.read_bytes()
    cut = blob.index(b"\n\n") + 2
    return blob[:cut], blob[cut:]


def _header(**fields) -> bytes:
    lines = ["NRRD0004", "type: short", "dimension: 3", "space: left-posterior-superior",
             "sizes: 48 40 20", "space directions: (0.8,0,0) (0,0.8,0) (0,0,2.5)",
             "endian: little", "encoding: raw", "space origin: (0,0,0)"]
    for key, value in fields.items():
        key = key.replace("_", " ")
        lines = [ln for ln in lines if not ln.startswith(key + ":")]
        if value is not None:
            lines.append(f"{key}: {value}")
    return ("\n".join(lines) + "\n\n").encode("ascii")


def _raw():
    return ct_hu().astype("<i2").tobytes(order="F")


@case("ct-nrrd", "raw data missing its last 1000 bytes", DECLARES)
def nrrd_raw_truncated(d):
    p = _ct(d)
    p.write_bytes(p.read_bytes()[:-1000])
    return drr("ct.nrrd")


@case("ct-nrrd", "the header alone, no data", DECLARES)
def nrrd_header_only(d):
    head, _ = _split(_ct(d))
    (d / "ct.nrrd").write_bytes(head)
    return drr("ct.nrrd")


@case("ct-nrrd", "sizes 30000 30000 30000 over a 77 kB raw payload", DECLARES)
def nrrd_huge_declared_raw(d):
    (d / "ct.nrrd").write_bytes(_header(sizes="30000 30000 30000") + _raw())
    return drr("ct.nrrd")


@case("ct-nrrd", "sizes 30000 30000 30000 over a small gzip payload", DECLARES)
def nrrd_huge_declared_gzip(d):
    (d / "ct.nrrd").write_bytes(_header(sizes="30000 30000 30000", encoding="gzip")
                                + gzip.compress(_raw()))
    return drr("ct.nrrd")


@case("ct-nrrd", "gzip payload cut in half", DECLARES + ("corrupt",))
def nrrd_gzip_truncated(d):
    z = gzip.compress(_raw())
    (d / "ct.nrrd").write_bytes(_header(encoding="gzip") + z[: len(z) // 2])
    return drr("ct.nrrd")


@case("ct-nrrd", "gzip payload that inflates to 8x what the header declares (a bomb)", ("more than",))
def nrrd_gzip_bomb(d):
    (d / "ct.nrrd").write_bytes(_header(encoding="gzip") + gzip.compress(_raw() * 8))
    return drr("ct.nrrd")


@case("ct-nrrd", "bzip2 payload cut in half", DECLARES + ("corrupt",))
def nrrd_bzip2_truncated(d):
    z = bz2.compress(_raw())
    (d / "ct.nrrd").write_bytes(_header(encoding="bzip2") + z[: len(z) // 2])
    return drr("ct.nrrd")


@case("ct-nrrd", "encoding 'gzip' over bytes that are not gzip", ("corrupt",))
def nrrd_gzip_garbage(d):
    (d / "ct.nrrd").write_bytes(_header(encoding="gzip") + np.random.default_rng(0).bytes(5000))
    return drr("ct.nrrd")


@case("ct-nrrd", "an unknown encoding", ("encoding",))
def nrrd_unknown_encoding(d):
    (d / "ct.nrrd").write_bytes(_header(encoding="zstd") + _raw())
    return drr("ct.nrrd")


@case("ct-nrrd", "random bytes named .nrrd", NRRD_WORDS)
def nrrd_random_bytes(d):
    (d / "ct.nrrd").write_bytes(np.random.default_rng(1).bytes(3000))
    return drr("ct.nrrd")


@case("ct-nrrd", "magic line 'NRRD0004' replaced", NRRD_WORDS)
def nrrd_bad_magic(d):
    (d / "ct.nrrd").write_bytes(b"NRXD0004" + _header()[8:] + _raw())
    return drr("ct.nrrd")


@case("ct-nrrd", "sizes field is not numbers", NRRD_WORDS)
def nrrd_bad_sizes(d):
    (d / "ct.nrrd").write_bytes(_header(sizes="48 forty 20") + _raw())
    return drr("ct.nrrd")


@case("ct-nrrd", "the required 'type' field is missing", ("lacks", "type", "nrrd"))
def nrrd_missing_type(d):
    (d / "ct.nrrd").write_bytes(_header(type=None) + _raw())
    return drr("ct.nrrd")


@case("ct-nrrd", "a negative size", ("negative", "nrrd"))
def nrrd_negative_size(d):
    (d / "ct.nrrd").write_bytes(_header(sizes="48 -40 20") + _raw())
    return drr("ct.nrrd")


@case("ct-nrrd", "no 'space' field and none configured", ("space",))
def nrrd_no_space(d):
    (d / "ct.nrrd").write_bytes(_header(space=None, space_dimension=3) + _raw())
    return drr("ct.nrrd")


@case("ct-nrrd", "an unsupported space (scanner-xyz)", ("unsupported nrrd space",))
def nrrd_unsupported_space(d):
    (d / "ct.nrrd").write_bytes(_header(space="scanner-xyz") + _raw())
    return drr("ct.nrrd")


@case("ct-nrrd", "a 2D image", ("dimensionality",))
def nrrd_2d(d):
    head = _header(dimension=2, sizes="48 40", space_directions="(0.8,0,0) (0,0.8,0)")
    (d / "ct.nrrd").write_bytes(head + ct_hu()[:, :, 3].astype("<i2").tobytes(order="F"))
    return drr("ct.nrrd")


@case("ct-nrrd", "a 4D series (3 volumes on a list axis)", ("dimensionality",))
def nrrd_4d(d):
    data = np.stack([ct_hu(seed=s) for s in range(3)], axis=0)
    dirs = np.vstack([np.full(3, np.nan), np.diag(SPACING)])
    write_nrrd(d / "ct.nrrd", data, space_directions=dirs, kinds=["list", "domain", "domain", "domain"])
    return drr("ct.nrrd")


@case("ct-nrrd", "a zero space-direction vector (zero spacing)", ("spacing",))
def nrrd_zero_spacing(d):
    (d / "ct.nrrd").write_bytes(_header(space_directions="(0.8,0,0) (0,0,0) (0,0,2.5)") + _raw())
    return drr("ct.nrrd")


@case("ct-nrrd", "negative per-axis 'spacings' without directions", ("spacing",))
def nrrd_negative_spacings(d):
    (d / "ct.nrrd").write_bytes(_header(space_directions=None, spacings="-0.8 0.8 2.5") + _raw())
    return drr("ct.nrrd")


@case("ct-nrrd", "absurd spacing: 5 m between slices", ("spacing",))
def nrrd_absurd_spacing(d):
    (d / "ct.nrrd").write_bytes(_header(space_directions="(0.8,0,0) (0,0.8,0) (0,0,5000)") + _raw())
    return drr("ct.nrrd")


@case("ct-nrrd", "NaN in the space origin", ("geometry", "finite", "nrrd"))
def nrrd_nan_origin(d):
    (d / "ct.nrrd").write_bytes(_header(space_origin="(nan,0,0)") + _raw())
    return drr("ct.nrrd")


@case("ct-nrrd", "sheared space directions", ("shear",))
def nrrd_sheared(d):
    (d / "ct.nrrd").write_bytes(_header(space_directions="(0.8,0,0) (0.4,0.8,0) (0,0,2.5)") + _raw())
    return drr("ct.nrrd")


@case("ct-nrrd", "detached header whose data file is missing", ("cannot read the data file",))
def nrrd_detached_missing(d):
    (d / "ct.nhdr").write_bytes(_header(data_file="ct.raw"))
    return drr("ct.nhdr")


@case("ct-nrrd", "detached header whose data file is short", DECLARES)
def nrrd_detached_short(d):
    (d / "ct.nhdr").write_bytes(_header(data_file="ct.raw"))
    (d / "ct.raw").write_bytes(_raw()[:5000])
    return drr("ct.nhdr")


@case("ct-nrrd", "float samples with NaN", ("nan",))
def nrrd_nan(d):
    hu = ct_hu().astype(np.float32)
    hu[5, 5, 5] = np.nan
    write_nrrd(d / "ct.nrrd", hu)
    return drr("ct.nrrd")
