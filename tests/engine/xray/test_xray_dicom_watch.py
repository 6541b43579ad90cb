"""Watching the C-arm's export folder: settle before reading, read once, survive bad files."""

import numpy as np
import pytest

from engine.xray.dicom_source import DicomSource
from engine.xray.source import XRaySourceError


@pytest.fixture
def watch_cfg(cfg, xray_cfg, tmp_path):
    folder = tmp_path / "export"
    folder.mkdir()
    return xray_cfg(cfg, source="dicom", dicom={"folder": str(folder), "settle_s": 1.0,
                                                "scan_interval_s": 0.0})


def image(value):
    a = np.full((32, 32), value, np.uint16)
    a[3, 4] = 60000
    return a


def test_growing_file_is_read_once_when_stable(watch_cfg, xray_cfg, clock, tmp_path, dicom_file):
    folder = tmp_path / "export"
    data = dicom_file(tmp_path / "whole.dcm", image(700)).read_bytes()
    src = DicomSource(xray_cfg(watch_cfg, latency_s=1.25), clock=clock)
    src.start()
    target = folder / "IMG0001"
    chunks = [data[:100], data[100:1000], data[1000:]]
    with open(target, "wb") as f:
        first_seen = None
        for chunk in chunks:              # the exporter writes in pieces, 0.6 s apart, scans between
            f.write(chunk)
            f.flush()
            assert src.poll() == []       # grown since the last scan: not settled
            first_seen = first_seen or clock()
            clock.advance(0.6)
    assert src.poll() == []               # unchanged for 0.6 s
    clock.advance(0.3)
    assert src.poll() == []               # 0.9 s
    clock.advance(0.2)
    got = src.poll()
    assert len(got) == 1
    np.testing.assert_array_equal(got[0].image, image(700))
    assert got[0].t_exposure == pytest.approx(first_seen - 1.25)   # first sight minus the export delay
    for _ in range(5):
        clock.advance(2.0)
        assert src.poll() == []
    assert src.stats().images == 1 and src.stats().rejected == 0
    src.stop()


def test_files_present_at_start_are_left_alone(watch_cfg, clock, tmp_path, dicom_file):
    folder = tmp_path / "export"
    dicom_file(folder / "old.dcm", image(1))
    src = DicomSource(watch_cfg, clock=clock)
    src.start()
    assert src.skipped_at_start == 1
    dicom_file(folder / "new.dcm", image(2))
    (folder / ".partial").write_bytes(b"x" * 100)       # hidden: an exporter's temp file
    (folder / "empty.dcm").write_bytes(b"")
    (folder / "sub").mkdir()
    assert src.poll() == []
    clock.advance(1.5)
    got = src.poll()
    assert [int(g.image[0, 0]) for g in got] == [2]
    assert src.stats().rejected == 0


def test_corrupt_file_counted_once_and_never_reread(watch_cfg, clock, tmp_path, dicom_file, caplog):
    folder = tmp_path / "export"
    src = DicomSource(watch_cfg, clock=clock)
    src.start()
    (folder / "PATIENT_NAME_0001.dcm").write_bytes(b"garbage" * 100)
    src.poll()
    clock.advance(1.5)
    assert src.poll() == []
    assert src.stats().rejected == 1 and "not a DICOM file" in src.stats().last_error
    assert "PATIENT_NAME" not in caplog.text and "file-" in caplog.text
    dicom_file(folder / "good.dcm", image(3))
    for _ in range(4):
        src.poll()
        clock.advance(1.0)
    assert src.stats().rejected == 1 and src.stats().images == 1
    src.stop()


def test_file_deleted_before_settling_is_forgotten(watch_cfg, clock, tmp_path, dicom_file):
    folder = tmp_path / "export"
    src = DicomSource(watch_cfg, clock=clock)
    src.start()
    p = dicom_file(folder / "a.dcm", image(4))
    src.poll()
    p.unlink()
    clock.advance(2.0)
    assert src.poll() == [] and src.stats().rejected == 0


def test_scan_interval_limits_scans(watch_cfg, clock, tmp_path, dicom_file, xray_cfg):
    c = xray_cfg(watch_cfg, dicom={"scan_interval_s": 0.5})
    src = DicomSource(c, clock=clock)
    src.start()
    dicom_file(tmp_path / "export" / "a.dcm", image(5))
    src.poll()                      # first scan: seen
    clock.advance(1.2)
    assert len(src.poll()) == 1


def test_missing_folder_is_a_clear_error(cfg, xray_cfg, tmp_path, clock):
    src = DicomSource(xray_cfg(cfg, dicom={"folder": str(tmp_path / "nope")}), clock=clock)
    with pytest.raises(XRaySourceError, match="not a folder"):
        src.start()
