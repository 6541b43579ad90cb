"""The declared-size guard (engine/ct/io_size.py): exact sizes pass, short data is refused
with the numbers, and the gzip shortcuts (ratio bound, ISIZE) agree with a full count."""

from __future__ import annotations

import bz2
import gzip

import nibabel as nib
import numpy as np
import pytest

from engine.ct import io_size
from engine.ct.io import load_ct
from engine.ct.volume import CTLoadError

PAYLOAD = np.random.default_rng(0).integers(0, 4000, 30000).astype("<u2").tobytes()   # 60000 bytes


def _file(tmp_path, name, blob):
    p = tmp_path / name
    p.write_bytes(blob)
    return p


def test_raw_exact_passes_short_is_refused_with_both_sizes(tmp_path):
    p = _file(tmp_path, "d.raw", b"H" * 100 + PAYLOAD)
    io_size.check_raw("x", p, 100, 60000)
    with pytest.raises(CTLoadError, match="declares 60001 bytes of voxel data but the file holds 60000 bytes"):
        io_size.check_raw("x", p, 100, 60001)
    with pytest.raises(CTLoadError, match="past the end"):
        io_size.check_raw("x", p, 70000, 1)


@pytest.mark.parametrize("blob, members", [
    (gzip.compress(PAYLOAD), 1),
    (gzip.compress(PAYLOAD[:20000]) + gzip.compress(PAYLOAD[20000:]), 2),   # ISIZE: last member only
])
def test_gzip_single_and_multi_member_counted_exactly(tmp_path, blob, members):
    p = _file(tmp_path, "d.gz", blob)
    io_size.check_compressed("x", p, 0, 60000, "gzip")                # what it holds
    io_size.check_compressed("x", p, 0, 60000, "gzip", exact=True)
    with pytest.raises(CTLoadError, match="holds \\(decompressed\\) 60000 bytes"):
        io_size.check_compressed("x", p, 0, 60001, "gzip")
    with pytest.raises(CTLoadError, match="more than"):
        io_size.check_compressed("x", p, 0, 59999, "gzip", exact=True)
    io_size.check_compressed("x", p, 0, 59999, "gzip")                # a reader that stops early


def test_gzip_beyond_deflate_ratio_is_refused_without_reading(tmp_path, monkeypatch):
    p = _file(tmp_path, "d.gz", gzip.compress(PAYLOAD))
    monkeypatch.setattr(io_size, "_count", lambda *a: pytest.fail("the stream was read"))
    n = p.stat().st_size
    with pytest.raises(CTLoadError, match="cannot expand"):
        io_size.check_compressed("x", p, 0, 1033 * n, "gzip")


def test_cut_and_corrupt_streams(tmp_path):
    z = gzip.compress(PAYLOAD)
    p = _file(tmp_path, "cut.gz", z[: len(z) // 2])
    with pytest.raises(CTLoadError, match="cut off"):
        io_size.check_compressed("x", p, 0, 60000, "gzip")
    p = _file(tmp_path, "bad.gz", b"\x1f\x8b" + b"\0" * 100)
    with pytest.raises(CTLoadError, match="corrupt gzip"):
        io_size.check_compressed("x", p, 0, 60000, "gzip")
    p = _file(tmp_path, "d.bz2", b"HEAD" + bz2.compress(PAYLOAD))
    io_size.check_compressed("x", p, 4, 60000, "bzip2", exact=True)
    with pytest.raises(CTLoadError, match="declares"):
        io_size.check_compressed("x", p, 4, 70000, "bzip2")


def test_voxel_count_cap_and_negative_sizes():
    assert io_size.declared_voxels("x", (30000, 30000, 30000)) == 27 * 10**12   # no int overflow
    with pytest.raises(CTLoadError, match="more than"):
        io_size.check_voxel_count("x", (2048, 2048, 1024))
    with pytest.raises(CTLoadError, match="negative"):
        io_size.declared_voxels("x", (4, -4, 4))


def test_a_loader_refuses_before_nibabel_allocates(tmp_path, monkeypatch):
    """The 54 TB header never reaches nibabel's data read."""
    nib.save(nib.Nifti1Image(np.zeros((4, 4, 4), np.int16), np.eye(4)), tmp_path / "h.nii")
    blob = bytearray((tmp_path / "h.nii").read_bytes())
    blob[40:48] = np.array([3, 30000, 30000, 30000], "<i2").tobytes()
    (tmp_path / "h.nii").write_bytes(bytes(blob))
    monkeypatch.setattr(np, "asanyarray", lambda *a, **k: pytest.fail("voxel data was read"))
    with pytest.raises(CTLoadError, match="declares 54 TB of voxel data but the file holds 128 bytes"):
        load_ct(tmp_path / "h.nii")
