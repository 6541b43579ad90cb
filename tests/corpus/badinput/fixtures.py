"""Good inputs the cases break: a real-CT-like volume, its writers (NIfTI, NRRD, DICOM), a
valid view and a valid session. Shared ones live in ``<root>/_shared`` (``SHARED``); a
case refers to them relative to its own folder (``VIEW``, ``CT``, ``SESSION``).

The CT is what a scanner writes, small: soft tissue (40 HU) in an ellipse with a bone ring
(cortex 1200 HU around 250 HU cancellous), a gas pocket, air (-1000) around, noise, on an
anisotropic grid (0.8 x 0.8 x 2.5 mm); stored as raw = HU + 1024 with a rescale intercept
of -1024, as CT scanners do.
"""

from __future__ import annotations

import json
import random
import shutil
from pathlib import Path

import numpy as np

SHARED = "_shared"
VIEW = f"../{SHARED}/view.json"
CT = f"../{SHARED}/ct.nii.gz"
SESSION = f"../{SHARED}/session"
SHAPE = (48, 40, 20)
SPACING = (0.8, 0.8, 2.5)
ORIGIN_LPS = (-19.0, -15.0, 100.0)


def ct_hu(shape=SHAPE, seed: int = 0) -> np.ndarray:
    """HU (int16) of the small real-CT-like volume, indexed [i, j, k]."""
    i, j, k = np.meshgrid(*[np.linspace(-1, 1, n) for n in shape], indexing="ij")
    r = np.hypot(i / 0.85, j / 0.7)
    hu = np.where(r < 1.0, 40.0, -1000.0)
    bone = np.hypot(i - 0.3, j + 0.1)
    hu = np.where(bone < 0.25, 1200.0, hu)
    hu = np.where(bone < 0.17, 250.0, hu)
    hu = np.where(np.hypot(i + 0.4, j - 0.2) < 0.12, -700.0, hu)   # bowel gas
    hu = hu + np.random.default_rng(seed).normal(0.0, 12.0, shape) + 30.0 * k
    return np.clip(np.round(hu), -1024, 3071).astype(np.int16)


def lps_affine(spacing=SPACING, origin=ORIGIN_LPS) -> np.ndarray:
    a = np.diag([*map(float, spacing), 1.0])
    a[:3, 3] = origin
    return a


def write_nifti(path: Path, data: np.ndarray, affine_lps=None, *, slope=None, inter=None,
                qform_only: bool = False) -> Path:
    """A NIfTI-1 file (RAS affine = LPS flipped) with the given samples and rescale."""
    import nibabel as nib

    ras = np.diag([-1.0, -1.0, 1.0, 1.0]) @ (lps_affine() if affine_lps is None else affine_lps)
    img = nib.Nifti1Image(data, None if qform_only else ras)
    if qform_only:
        img.set_qform(ras, code=1)
    img.header.set_xyzt_units("mm")
    if slope is not None or inter is not None:
        img.header.set_slope_inter(1.0 if slope is None else slope, 0.0 if inter is None else inter)
    nib.save(img, str(path))
    return Path(path)


def write_ct_nifti(path: Path, hu=None, **kw) -> Path:
    """The CT as a scanner stores it: uint16 raw = HU + 1024, scl_inter -1024."""
    hu = ct_hu() if hu is None else hu
    return write_nifti(path, (hu.astype(np.int32) + 1024).astype(np.uint16), slope=1.0, inter=-1024.0, **kw)


def write_nrrd(path: Path, data: np.ndarray, **header) -> Path:
    import nrrd

    fields = {"space": "left-posterior-superior", "space directions": np.diag(SPACING),
              "space origin": np.array(ORIGIN_LPS), "encoding": "raw"}
    fields.update({k.replace("_", " "): v for k, v in header.items()})
    fields = {k: v for k, v in fields.items() if v is not None}
    nrrd.write(str(path), data, fields, index_order="F")
    return Path(path)


def dicom_slice(path: Path, raw_ij: np.ndarray, position, series_uid: str, *, modality="CT",
                spacing=(SPACING[1], SPACING[0]), intercept="-1024", slope="1", **extra) -> Path:
    """One CT slice: ``raw_ij[i, j]`` stored as rows j, columns i (uint16), LPS axes."""
    from pydicom.dataset import FileDataset, FileMetaDataset
    from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = CTImageStorage
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = FileDataset(str(path), {}, file_meta=meta, preamble=b"\0" * 128)
    ds.SOPClassUID, ds.SOPInstanceUID = CTImageStorage, meta.MediaStorageSOPInstanceUID
    ds.Modality, ds.SeriesInstanceUID = modality, series_uid
    ds.PatientName, ds.PatientID = "Corpus^Case", "CORPUS-1"
    ds.ImageOrientationPatient = ["1", "0", "0", "0", "1", "0"]
    ds.ImagePositionPatient = [f"{x:.4f}" for x in position]
    ds.PixelSpacing = [f"{s:g}" for s in spacing]
    ds.Rows, ds.Columns = raw_ij.shape[1], raw_ij.shape[0]
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 0
    if intercept is not None:
        ds.RescaleIntercept, ds.RescaleSlope = intercept, slope
    for key, value in extra.items():
        setattr(ds, key, value)
    ds.PixelData = np.ascontiguousarray(raw_ij.T.astype(np.uint16)).tobytes()
    ds.save_as(str(path), enforce_file_format=True)
    return Path(path)


def write_dicom_series(folder: Path, hu=None, *, seed: int = 0, raw=None, **kw) -> list[Path]:
    """The CT as a DICOM series (raw = HU + 1024, intercept -1024), shuffled file names."""
    from pydicom.uid import generate_uid

    folder.mkdir(exist_ok=True)
    raw = (ct_hu() if hu is None else hu).astype(np.int32) + 1024 if raw is None else raw
    uid, rng = generate_uid(), random.Random(seed)
    files = []
    for k in range(raw.shape[2]):
        pos = np.array(ORIGIN_LPS) + [0.0, 0.0, k * SPACING[2]]
        files.append(dicom_slice(folder / f"IM{rng.getrandbits(32):08x}", raw[:, :, k], pos, uid, **kw))
    return files


def view_dict(width: int = 24) -> dict:
    """A valid VIEW.json looking at the CT's centre along +y (AP) from 500 mm."""
    from engine.geometry import intrinsics, look_at

    centre = np.array(ORIGIN_LPS) + (np.array(SHAPE) - 1) / 2.0 * SPACING
    pose = look_at(centre - [0.0, 500.0, 0.0], centre, [0.0, 0.0, 1.0])
    return {"K": intrinsics(4.0 * width, (width - 1) / 2, (width - 1) / 2).tolist(),
            "width": width, "height": width, "T_pre_source": pose.to_list()}


def write_session(folder: Path) -> Path:
    """A small valid session (one side begun, two shots) that ``report`` reads."""
    from engine.config import Config, SessionConfig
    from engine.session import Session

    t = [100.0]
    s = Session.create(folder, Config(session=SessionConfig(min_free_gb=0.0)), ct_sha256="ab" * 32,
                       clock=lambda: t[0])
    s.select_side("left")
    K = np.array([[400.0, 0, 15.5], [0, 400.0, 11.5], [0, 0, 1]])
    for n in range(2):
        t[0] += 5.0
        img = np.random.default_rng(n).normal(100, 10, (24, 32)).astype(np.float32)
        s.record_shot(img, K, np.eye(4), {"CarmToTracker": np.eye(4)}, flags={"moved": False})
    s.accept()
    s.close()
    return folder


def copy_session(d: Path, name: str = "session") -> Path:
    """A fresh copy of the shared session in the case folder, to break."""
    return Path(shutil.copytree(d / SESSION, d / name))


def write_shared(folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "view.json").write_text(json.dumps(view_dict()))
    write_ct_nifti(folder / "ct.nii.gz")
    write_session(folder / "session")
