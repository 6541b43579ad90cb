"""Fixtures for X-ray source tests: small DICOM files (``clock`` and ``cfg`` come from tests/conftest.py)."""

import dataclasses

import numpy as np
import pytest


def with_xray(cfg, **changes):
    """A copy of ``cfg`` with ``xray`` fields (and nested ``dicom``/``grabber``/``igtl`` dicts) changed."""
    x = cfg.xray
    for k in ("dicom", "grabber", "igtl"):
        if k in changes and isinstance(changes[k], dict):
            changes[k] = dataclasses.replace(getattr(x, k), **changes[k])
    return dataclasses.replace(cfg, xray=dataclasses.replace(x, **changes))


def write_dicom(path, arr, photometric="MONOCHROME2", modality="DX", bits_stored=None,
                sdd=None, spacing=None, flip=None, rotation=None, rescale=None, patient=None,
                fov_rotation=None, fov_flip=None, sign=None, relationship=None, presentation_lut=None,
                frame_time_ms=None, positioner=None):
    """Write a minimal greyscale DICOM (Explicit VR Little Endian); a 3D ``arr`` is multi-frame.
    ``flip``/``rotation``: the presentation hints (0070,0041/0042); ``fov_rotation``/``fov_flip``:
    (0018,7032/7034); ``sign``/``relationship``/``presentation_lut``: the polarity tags;
    ``spacing``: one number or (row, column); ``positioner``: (primary, secondary) degrees."""
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    sop = {"DX": "1.2.840.10008.5.1.4.1.1.1.1", "XA": "1.2.840.10008.5.1.4.1.1.12.1",
           "CR": "1.2.840.10008.5.1.4.1.1.1", "RF": "1.2.840.10008.5.1.4.1.1.12.2"}[modality]
    ds = Dataset()
    ds.file_meta = FileMetaDataset()
    ds.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds.file_meta.MediaStorageSOPClassUID = sop
    ds.SOPClassUID = sop
    ds.Modality = modality
    ds.StudyInstanceUID, ds.SeriesInstanceUID = generate_uid(), generate_uid()
    arr = np.asarray(arr)
    ds.set_pixel_data(arr, photometric, bits_stored or arr.dtype.itemsize * 8)
    ds.file_meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID
    if sdd is not None:
        ds.DistanceSourceToDetector = sdd
    if spacing is not None:
        ds.ImagerPixelSpacing = list(spacing) if np.ndim(spacing) else [spacing, spacing]
    if fov_rotation is not None:
        ds.FieldOfViewRotation = str(fov_rotation)
    if fov_flip is not None:
        ds.FieldOfViewHorizontalFlip = fov_flip
    if sign is not None:
        ds.PixelIntensityRelationshipSign = sign
    if relationship is not None:
        ds.PixelIntensityRelationship = relationship
    if presentation_lut is not None:
        ds.PresentationLUTShape = presentation_lut
    if frame_time_ms is not None:
        ds.FrameTime = frame_time_ms
    if positioner is not None:
        ds.PositionerPrimaryAngle, ds.PositionerSecondaryAngle = positioner
    if flip is not None:
        ds.ImageHorizontalFlip = flip
    if rotation is not None:
        ds.ImageRotation = rotation
    if rescale is not None:
        ds.RescaleSlope, ds.RescaleIntercept = rescale
    if patient is not None:
        ds.PatientName, ds.PatientID = patient
    ds.save_as(path, enforce_file_format=True)
    return path


@pytest.fixture
def xray_cfg():
    """``xray_cfg(cfg, **xray_changes)``: a config copy with X-ray settings changed."""
    return with_xray


@pytest.fixture
def dicom_file():
    """``dicom_file(path, arr, **tags)``: write a small DICOM file (see ``write_dicom``)."""
    return write_dicom
