"""DICOM import: pixel values, polarity, orientation tags, geometry checks, privacy, bad files."""

import logging

import numpy as np
import pytest

from engine.config import ImageTransform
from engine.xray.dicom_read import read_dicom
from engine.xray.dicom_source import DicomSource
from engine.xray.source import XRayImportError


def marked(h=40, w=60, r=5, c=17, value=4000, dtype=np.uint16):
    a = np.full((h, w), 100, dtype)
    a[r, c] = value
    return a


def where_max(img):
    return tuple(int(x) for x in np.unravel_index(np.argmax(img), img.shape))


@pytest.mark.parametrize("modality", ["DX", "CR"])
def test_plain_16bit_radiograph_reads_as_stored(tmp_path, cfg, dicom_file, modality):
    a = marked()
    img = read_dicom(dicom_file(tmp_path / "a.dcm", a, modality=modality), cfg, 12.5)
    assert img.image.dtype == np.uint16 and img.image.shape == (40, 60)
    np.testing.assert_array_equal(img.image, a)
    assert img.t_exposure == 12.5 and img.source == "dicom" and img.exposure_s == cfg.xray.exposure_s
    f = cfg.carm.sdd_mm / (cfg.carm.detector_mm / 60)        # no geometry tags: the configured C-arm
    np.testing.assert_allclose(img.K, [[f, 0, 29.5], [0, f, 19.5], [0, 0, 1]])
    assert img.meta["K_from"] == "carm" and any("no Imager Pixel Spacing" in w for w in img.warnings)
    assert "patient" not in img.meta and img.meta["Modality"] == modality
    assert not img.image.flags.writeable


def test_k_from_the_file_for_binned_and_zoomed_exports(tmp_path, cfg, dicom_file):
    # a 2x2-binned export of the 0.194 mm detector: 0.388 mm pixels, f = 1020 / 0.388 = 2628.87 px
    img = read_dicom(dicom_file(tmp_path / "a.dcm", marked(h=40, w=60), sdd=1020.0, spacing=0.388), cfg, 0.0)
    np.testing.assert_allclose(img.K, [[2628.8659793814433, 0, 29.5], [0, 2628.8659793814433, 19.5], [0, 0, 1]])
    assert img.meta["K_from"] == "file"
    # unequal spacing (row 0.30, column 0.20) at SDD 1000: fu = 5000, fv = 3333.33
    img = read_dicom(dicom_file(tmp_path / "b.dcm", marked(), sdd=1000.0, spacing=(0.30, 0.20)), cfg, 0.0)
    np.testing.assert_allclose(img.K[:2, :2], [[5000.0, 0], [0, 1000.0 / 0.3]])
    # the same file turned by 90 degrees on the detector: the axes (and spacings) swap
    img = read_dicom(dicom_file(tmp_path / "c.dcm", marked(), sdd=1000.0, spacing=(0.30, 0.20), fov_rotation=90),
                     cfg, 0.0)
    assert img.image.shape == (60, 40)
    np.testing.assert_allclose(img.K, [[1000.0 / 0.3, 0, 19.5], [0, 5000.0, 29.5], [0, 0, 1]])


def test_configured_carm_intrinsics_win_when_asked(tmp_path, cfg, dicom_file, xray_cfg):
    c = xray_cfg(cfg, dicom={"intrinsics": "carm"})
    img = read_dicom(dicom_file(tmp_path / "a.dcm", marked(), sdd=1020.0, spacing=0.388), c, 0.0)
    f = cfg.carm.sdd_mm / (cfg.carm.detector_mm / 60)
    assert img.K[0, 0] == pytest.approx(f) and img.meta["K_from"] == "carm"


def test_field_of_view_rotation_and_flip_are_undone(tmp_path, cfg, dicom_file):
    # a detector-frame image D with a mark at (row 5, col 17); the C-arm stores it rotated
    # clockwise by 90 degrees (then flipped when asked): the reader must give D back
    D = marked()
    for rot in (90, 180, 270):
        for flip in ("NO", "YES"):
            stored = np.rot90(D, k=-rot // 90)               # clockwise
            if flip == "YES":
                stored = stored[:, ::-1]
            img = read_dicom(dicom_file(tmp_path / f"{rot}{flip}.dcm", np.ascontiguousarray(stored),
                                        fov_rotation=rot, fov_flip=flip), cfg, 0.0)
            np.testing.assert_array_equal(img.image, D)
            assert img.meta["field_of_view"] == {"rotation_deg": rot, "horizontal_flip": flip == "YES"}


def test_presentation_hints_never_touch_geometry(tmp_path, cfg, dicom_file):
    img = read_dicom(dicom_file(tmp_path / "a.dcm", marked(), flip="Y", rotation=90), cfg, 0.0)
    assert img.image.shape == (40, 60) and where_max(img.image) == (5, 17)
    assert img.meta["presentation_hints"] == {"ImageRotation": "90", "ImageHorizontalFlip": "Y"}


def test_configured_image_to_detector_comes_after_the_tags(tmp_path, cfg, dicom_file, xray_cfg):
    c = xray_cfg(cfg, image_to_detector=ImageTransform(flip_vertical=True))
    stored = np.ascontiguousarray(np.rot90(marked(), k=-1))          # stored turned 90 degrees clockwise
    img = read_dicom(dicom_file(tmp_path / "a.dcm", stored, fov_rotation=90), c, 0.0)
    assert where_max(img.image) == (40 - 1 - 5, 17)


@pytest.mark.parametrize("tags, inverted", [
    ({"photometric": "MONOCHROME1"}, True),
    ({"photometric": "MONOCHROME2"}, False),
    ({"photometric": "MONOCHROME2", "presentation_lut": "INVERSE"}, True),
    ({"photometric": "MONOCHROME2", "sign": -1}, False),      # higher = less beam = more attenuation
    ({"photometric": "MONOCHROME2", "sign": 1}, True),        # higher = more beam: inverted
    ({"photometric": "MONOCHROME1", "sign": -1}, False),      # the sign tag is physics, it wins
    ({"modality": "XA", "relationship": "LIN"}, True),        # proportional to beam intensity
    ({"modality": "XA", "relationship": "LOG"}, True),
    ({"modality": "RF", "relationship": "DISP"}, True),       # a fluoroscopy monitor: bone dark
])
def test_polarity_from_the_tags(tmp_path, cfg, dicom_file, tags, inverted):
    a = marked(value=4000)
    img = read_dicom(dicom_file(tmp_path / "a.dcm", a, bits_stored=12, **tags), cfg, 0.0)
    expect = 4095 - a.astype(np.int64) if inverted else a
    np.testing.assert_array_equal(img.image, expect)
    assert img.meta["polarity"].startswith("intensity" if inverted else "attenuation")


def test_polarity_override(tmp_path, cfg, dicom_file, xray_cfg):
    a = marked(value=4000)
    p = dicom_file(tmp_path / "a.dcm", a, bits_stored=12, modality="XA", relationship="LIN")
    img = read_dicom(p, xray_cfg(cfg, dicom={"polarity": "attenuation"}), 0.0)
    np.testing.assert_array_equal(img.image, a)
    img = read_dicom(dicom_file(tmp_path / "b.dcm", a, bits_stored=12), xray_cfg(cfg, dicom={"polarity": "intensity"}), 0.0)
    np.testing.assert_array_equal(img.image, 4095 - a.astype(np.int64))


def test_multiframe_last_or_each_with_frame_times(tmp_path, cfg, dicom_file, xray_cfg):
    frames = np.stack([marked(value=1000 + 100 * i) for i in range(4)])
    p = dicom_file(tmp_path / "cine.dcm", frames, modality="XA", relationship="DISP", frame_time_ms=66.7)
    from engine.xray.dicom_read import read_dicom_frames

    (last,) = read_dicom_frames(p, xray_cfg(cfg, dicom={"polarity": "attenuation"}), 50.0)
    assert last.image[5, 17] == 1300 and last.t_exposure == 50.0
    assert any("last frame" in w for w in last.warnings)
    each = read_dicom_frames(p, xray_cfg(cfg, dicom={"polarity": "attenuation", "multiframe": "each"}), 50.0)
    assert [int(i.image[5, 17]) for i in each] == [1000, 1100, 1200, 1300]
    np.testing.assert_allclose([i.t_exposure for i in each], [50.0 - 0.2001, 50.0 - 0.1334, 50.0 - 0.0667, 50.0])


def test_positioner_angles_are_kept_for_the_cross_check(tmp_path, cfg, dicom_file):
    img = read_dicom(dicom_file(tmp_path / "a.dcm", marked(), positioner=(30.0, -25.0)), cfg, 0.0)
    assert img.meta["positioner_deg"] == [30.0, -25.0]


def test_rescale_is_applied(tmp_path, cfg, dicom_file):
    a = marked(value=1000)
    img = read_dicom(dicom_file(tmp_path / "a.dcm", a, modality="CR", rescale=(0.5, -10.0)), cfg, 0.0)
    np.testing.assert_allclose(img.image, a * 0.5 - 10.0)
    assert img.image.dtype == np.uint16
    img = read_dicom(dicom_file(tmp_path / "b.dcm", a, modality="CR", rescale=(0.25, -30.0)), cfg, 0.0)
    assert img.image.dtype == np.float32                   # 25 - 30 < 0: not uint16
    np.testing.assert_allclose(img.image, a * 0.25 - 30.0)


def test_geometry_tags_checked_against_the_carm(tmp_path, cfg, dicom_file, caplog):
    good = cfg.carm.detector_mm / 60
    img = read_dicom(dicom_file(tmp_path / "a.dcm", marked(), sdd=cfg.carm.sdd_mm * 1.005, spacing=good),
                     cfg, 0.0)
    assert img.warnings == [] and img.meta["imager_pixel_spacing_mm"] == pytest.approx([good, good])
    src = DicomSource(cfg)
    with caplog.at_level(logging.WARNING):
        img = src.import_file(dicom_file(tmp_path / "b.dcm", marked(), sdd=1100.0, spacing=good * 1.03))
    assert img.meta["sdd_mm"] == 1100.0
    assert any("source-to-detector distance 1100.0 mm" in w for w in img.warnings)
    assert any("pixel spacing" in w for w in img.warnings)
    assert "1100.0 mm" in caplog.text


def test_patient_identity_kept_in_meta_only(tmp_path, cfg, dicom_file, caplog):
    path = dicom_file(tmp_path / "DOE_JOHN.dcm", marked(), sdd=1100.0, patient=("Doe^John", "PID-4711"))
    src = DicomSource(cfg)
    with caplog.at_level(logging.DEBUG):
        img = src.import_file(path)
        with pytest.raises(XRayImportError):
            src.import_file(tmp_path / "missing_DOE_JOHN.dcm")
    assert img.meta["patient"]["name"] == "Doe^John" and img.meta["patient"]["id"] == "PID-4711"
    assert "Doe" not in repr(img.meta) and "4711" not in repr(img.meta)
    assert "Doe" not in caplog.text and "DOE" not in caplog.text and "4711" not in caplog.text
    assert src.stats().images == 1 and src.stats().rejected == 1


@pytest.mark.parametrize("content", [b"", b"not a dicom at all" * 50, b"\0" * 128 + b"DICM" + b"\xff" * 300])
def test_bad_files_get_one_clear_error(tmp_path, cfg, content):
    p = tmp_path / "bad.dcm"
    p.write_bytes(content)
    src = DicomSource(cfg)
    with pytest.raises(XRayImportError) as exc:
        src.import_file(p)
    assert exc.value.what == str(p) and exc.value.reason
    assert src.stats().rejected == 1 and src.stats().images == 0


def test_truncated_pixel_data_and_no_pixel_data(tmp_path, cfg, dicom_file):
    p = dicom_file(tmp_path / "a.dcm", marked())
    p.write_bytes(p.read_bytes()[:-500])
    with pytest.raises(XRayImportError, match="unusable DICOM"):
        read_dicom(p, cfg, 0.0)
    from pydicom import dcmread

    ds = dcmread(dicom_file(tmp_path / "b.dcm", marked()))
    del ds.PixelData
    ds.save_as(tmp_path / "c.dcm")
    with pytest.raises(XRayImportError, match="no pixel data"):
        read_dicom(tmp_path / "c.dcm", cfg, 0.0)


def test_colour_is_refused(tmp_path, cfg):
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian

    ds = Dataset()
    ds.file_meta = FileMetaDataset()
    ds.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds.SOPClassUID = ds.file_meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.7"
    ds.set_pixel_data(np.zeros((8, 8, 3), np.uint8), "RGB", 8)
    ds.file_meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID
    ds.save_as(tmp_path / "rgb.dcm", enforce_file_format=True)
    with pytest.raises(XRayImportError, match="not a greyscale image"):
        read_dicom(tmp_path / "rgb.dcm", cfg, 0.0)


def test_oversize_file_is_refused_before_reading(tmp_path, cfg, dicom_file, xray_cfg):
    c = xray_cfg(cfg, dicom={"max_file_bytes": 1024})
    with pytest.raises(XRayImportError, match="over the 1024-byte limit"):
        read_dicom(dicom_file(tmp_path / "a.dcm", marked()), c, 0.0)


def test_damaged_files_never_raise_anything_else(tmp_path, cfg, dicom_file):
    data = dicom_file(tmp_path / "a.dcm", marked(), sdd=1020.0, spacing=0.2, flip="Y", rotation=90,
                      fov_rotation=90, fov_flip="YES", patient=("Doe^John", "1")).read_bytes()
    rng = np.random.default_rng(11)
    p = tmp_path / "b.dcm"
    for _ in range(80):
        b = bytearray(data)
        for j in rng.integers(0, len(b), rng.integers(1, 8)):
            b[j] = rng.integers(0, 256)
        p.write_bytes(bytes(b[:rng.integers(0, len(b) + 1)] if rng.random() < 0.3 else b))
        try:
            read_dicom(p, cfg, 0.0)
        except XRayImportError:
            pass
