"""The CT plausibility rules (engine/ct/plausibility.py): each rule refuses what it names, real
CTs and the phantom pass, and ``allow_non_ct`` lifts only the plausibility tier."""

from __future__ import annotations

import nibabel as nib
import numpy as np
import pytest

from engine.ct import plausibility as pl
from engine.ct.io import load_ct
from engine.ct.volume import CTLoadError

RNG = np.random.default_rng


def body(shape=(40, 36, 24), seed=0) -> np.ndarray:
    """A scanner-like int16 CT: tissue ellipse, bone disc, air around, noise."""
    i, j, _ = np.meshgrid(*[np.linspace(-1, 1, n) for n in shape], indexing="ij")
    hu = np.where(np.hypot(i / 0.8, j / 0.7) < 1, 40.0, -1000.0)
    hu = np.where(np.hypot(i - 0.2, j) < 0.2, 1100.0, hu)
    return np.clip(np.round(hu + RNG(seed).normal(0, 10, shape)), -1024, 3071).astype(np.int16)


def refused(data, stored=None, *words):
    stored = stored or pl.Stored(data.dtype)
    with pytest.raises(CTLoadError) as info:
        pl.check_ct("x", data, stored)
    reason = info.value.reason
    assert all(w in reason for w in words), reason
    return reason


@pytest.mark.parametrize("make, stored, words", [
    (lambda: body(), pl.Stored(np.dtype(np.int16), modality="MR"), ("Modality is MR", "allow_non_ct")),
    (lambda: RNG(0).integers(0, 256, (50, 50, 3)).astype(np.uint8), None, ("8-bit", "uint8")),
    (lambda: np.full((8, 8, 8), 40, np.int16), None, ("same value (40)",)),
    (lambda: np.linspace(-1000, 41000, 512).reshape(8, 8, 8), None, ("HU range",)),
    (lambda: RNG(1).random((8, 8, 8)).astype(np.float32), None, ("[0, 1]",)),
    (lambda: RNG(2).integers(0, 9, (8, 8, 8)).astype(np.int16), None, ("9 distinct", "label")),
    (lambda: body().astype(np.int32) + 1024, None, ("no air", "0.00%")),
    (lambda: body()[:, :, :3], None, ("fewer than 4",)),
])
def test_each_rule_refuses_what_it_names(make, stored, words):
    assert refused(make(), stored, *words).startswith("not a CT")


def test_air_rule_threshold_is_one_voxel_in_a_thousand():
    hu = np.full((10, 10, 10), 40, np.int16)           # 1000 voxels of tissue
    hu[0, 0, 0] = -1000                                 # 1 in 1000 air: enough
    hu[9, 9, 9] = 1200
    pl.check_ct("x", hu, pl.Stored(hu.dtype))
    hu = np.full((20, 10, 10), 40, np.int16)            # 1 in 2000: not enough
    hu[0, 0, 0], hu[9, 9, 9] = -1000, 1200
    refused(hu, None, "no air")
    hu[0, 0, 0] = -499                                  # above AIR_HU (-500) is not air
    refused(hu, None, "no air")


def test_nan_and_spacing_are_refused_even_with_allow_non_ct():
    hu = body().astype(np.float32)
    hu[1, 2, 3] = np.nan
    with pytest.raises(CTLoadError, match="1 samples are NaN"):
        pl.check_ct("x", hu, pl.Stored(hu.dtype), allow_non_ct=True)
    for spacing in ([0.0, 1, 1], [1, -0.5, 1], [1, 1, 60.0], [0.005, 1, 1], [1, np.nan, 1]):
        with pytest.raises(CTLoadError, match="spacing"):
            pl.check_spacing("x", spacing)
    pl.check_spacing("x", [0.01, 0.5, 50.0])            # both ends of SPACING_MM are allowed


def test_real_ct_shapes_pass(tmp_path):
    hu = body()
    pl.check_ct("x", hu, pl.Stored(np.dtype(np.int16)))                      # int16 HU
    raw = (hu.astype(np.int32) + 1024).astype(np.uint16)
    pl.check_ct("x", hu.astype(np.float32), pl.Stored(raw.dtype, rescaled=True))  # uint16 + intercept
    pl.check_ct("x", hu, pl.Stored(np.dtype(np.uint8), rescaled=True))       # 8-bit, but rescaled
    padded = hu.copy()
    padded[:3] = -3024                                                        # scanner padding
    pl.check_ct("x", padded, pl.Stored(padded.dtype, modality="CT"))
    # and through the loader: uint16 + scl_inter -1024, anisotropic 0.7 x 0.7 x 3 mm, RAS
    img = nib.Nifti1Image(raw, np.diag([-0.7, -0.7, 3.0, 1.0]))
    img.header.set_slope_inter(1.0, -1024.0)
    nib.save(img, tmp_path / "ct.nii.gz")
    vol = load_ct(tmp_path / "ct.nii.gz")
    assert np.array_equal(vol.hu, hu) and np.allclose(vol.spacing, [0.7, 0.7, 3.0])


def test_the_phantom_passes_every_rule():
    from engine.ct.phantom import build_phantom

    vol, _ = build_phantom(4.0)
    pl.check_ct("phantom", vol.hu, pl.Stored(vol.hu.dtype, modality="CT"))
    pl.check_spacing("phantom", vol.spacing)


def test_allow_non_ct_loads_a_cropped_volume_that_is_refused_by_default(tmp_path):
    crop = body()[12:28, 10:26, :]                      # tissue and bone, no air
    nib.save(nib.Nifti1Image(crop, np.eye(4)), tmp_path / "crop.nii.gz")
    with pytest.raises(CTLoadError, match="no air"):
        load_ct(tmp_path / "crop.nii.gz")
    assert np.array_equal(load_ct(tmp_path / "crop.nii.gz", allow_non_ct=True).hu, crop)


def test_configured_ct_honours_allow_non_ct(tmp_path):
    import dataclasses

    from engine.config import CTConfig, Config
    from engine.ct.source import load_configured_ct

    mr = RNG(3).gamma(2.0, 300.0, (16, 16, 8)).astype(np.int16)
    nib.save(nib.Nifti1Image(mr, np.eye(4)), tmp_path / "mr.nii.gz")
    cfg = Config(ct=CTConfig(path=str(tmp_path / "mr.nii.gz")))
    with pytest.raises(CTLoadError, match="not a CT"):
        load_configured_ct(cfg)
    cfg = dataclasses.replace(cfg, ct=dataclasses.replace(cfg.ct, allow_non_ct=True))
    assert load_configured_ct(cfg).volume.shape == (16, 16, 8)
