"""One DICOM X-ray file (DX, XA, CR, RF, secondary capture) into :class:`XRayImage`s.

The file's own geometry comes first (DESIGN.md "X-ray images into the detector frame";
the rules are in :mod:`engine.xray.dicom_geometry`):

- Pixels: the Modality LUT (or Rescale Slope/Intercept) is applied; then the image is put
  into the project's convention, **larger = more attenuation**, by the file's polarity tags
  (or ``xray.dicom.polarity`` when set): an image whose values follow the beam intensity
  (a fluoroscopy frame, MONOCHROME1, Pixel Intensity Relationship Sign +1) is inverted
  within the range its stored bits can take. No VOI window is applied (that is display).
- Orientation: (0018,7032/7034) Field of View Rotation / Horizontal Flip are undone into the
  detector frame; then the configured ``xray.image_to_detector`` (vendor quirks a marked
  phantom revealed). (0070,0041/0042) are display hints: recorded, never applied.
- ``K``: from a C-arm calibration when it measured one (``carm.K_detector``, scaled to the
  image), else from (0018,1164) Imager Pixel Spacing and (0018,1110) Distance Source to
  Detector (``xray.dicom.intrinsics: file``), or from the configured C-arm (``carm``); a file
  without those tags falls back to the configured C-arm with a warning. Either way, a disagreement with the configured C-arm beyond
  ``xray.geometry_tolerance`` is a warning.
- Multi-frame XA/RF (a cine loop): the last frame (last-image hold), or each frame as its
  own image (``xray.dicom.multiframe: each``), frame ``i`` exposed ``(n-1-i)`` frame times
  (0018,1063 / 0018,1065 / 0018,0040) before the last.
- (0018,1510/1511) Positioner Primary/Secondary Angles go to ``meta["positioner_deg"]`` for
  the procedure's cross-check against the tracked C-arm.

Privacy: patient name/ID go to ``meta["patient"]`` (redacted repr) only; the session keeps
them in its own folder. pydicom's own warnings are counted, not quoted (they may quote
element values). Errors: any problem is one :class:`XRayImportError`.
``warnings.catch_warnings`` is process-global: call this from one thread at a time (the
procedure thread).
"""

from __future__ import annotations

import os
import struct
import warnings

import numpy as np

from engine.config import Config
from engine.ct.volume import PatientIdentity
from engine.xray import dicom_geometry as geo
from engine.xray.source import XRayImage, XRayImportError, geometry_warnings, into_detector

MONOCHROME = ("MONOCHROME1", "MONOCHROME2")
_PROVENANCE = ("Modality", "SOPClassUID", "AcquisitionDateTime", "AcquisitionDate", "AcquisitionTime",
               "ContentDate", "ContentTime", "Manufacturer", "ManufacturerModelName")


def _float(ds, keyword):
    v = ds.get(keyword)
    if v is None or v == "":
        return None
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if np.isfinite(x) else None


def _floats(ds, keyword):
    from pydicom.multival import MultiValue

    v = ds.get(keyword)
    if v is None or v == "":
        return None
    try:
        vals = [float(x) for x in (v if isinstance(v, (list, tuple, MultiValue)) else [v])]
    except (TypeError, ValueError):
        return None
    return vals if vals and all(np.isfinite(vals)) and all(x > 0 for x in vals) else None


def _text(ds, keyword) -> str:
    return str(ds.get(keyword, "") or "").strip().upper()


def _modality_range(ds, apply_modality_lut) -> tuple[float, float]:
    """(lo, hi) the stored bits can take, through the Modality LUT."""
    bits = int(ds.get("BitsStored", ds.get("BitsAllocated", 16)))
    signed = int(ds.get("PixelRepresentation", 0)) == 1
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    r = np.asarray(apply_modality_lut(np.array([lo, hi], np.int64), ds), np.float64)
    return float(r.min()), float(r.max())


def _polarity(ds, cfg: Config, meta: dict) -> bool:
    """True if larger values (after the Modality LUT) mean more attenuation."""
    forced = cfg.xray.dicom.polarity
    if forced != "auto":
        meta["polarity"] = f"{forced} (xray.dicom.polarity)"
        return forced == "attenuation"
    sign = ds.get("PixelIntensityRelationshipSign")
    try:
        sign = int(sign) if sign not in (None, "") else None
    except (TypeError, ValueError):
        sign = None
    up, why = geo.grows_with_attenuation(_text(ds, "PhotometricInterpretation"), sign,
                                         _text(ds, "PixelIntensityRelationship"),
                                         _text(ds, "PresentationLUTShape"), _text(ds, "Modality"))
    meta["polarity"] = ("attenuation" if up else "intensity (inverted)") + f": {why}"
    return up


def _frames(ds, cfg: Config, warn: list[str]) -> list[np.ndarray]:
    """The stored frames to use, each 2D (``multiframe``: the last, or each)."""
    photometric = _text(ds, "PhotometricInterpretation")
    if photometric not in MONOCHROME or int(ds.get("SamplesPerPixel", 1)) != 1:
        raise ValueError(f"not a greyscale image (PhotometricInterpretation {photometric or 'missing'})")
    arr = ds.pixel_array
    n = int(ds.get("NumberOfFrames", 1) or 1)
    if n > 1 and arr.ndim == 3:
        if cfg.xray.dicom.multiframe == "last":
            warn.append(f"multi-frame image ({n} frames): the last frame is used")
            frames = [arr[-1]]
        else:
            frames = list(arr)
    else:
        frames = [arr]
    if any(f.ndim != 2 for f in frames):
        raise ValueError(f"pixel data of shape {arr.shape}, not 2D frames")
    return frames


def _convert(frame: np.ndarray, ds, attenuation_up: bool) -> np.ndarray:
    from pydicom.pixels import apply_modality_lut

    out = np.asarray(apply_modality_lut(frame, ds))
    if not attenuation_up:
        lo, hi = _modality_range(ds, apply_modality_lut)
        out = (lo + hi) - out.astype(np.float64)
    if np.issubdtype(out.dtype, np.integer) or np.all(out == np.round(out)):
        if out.min() >= 0 and out.max() <= 65535:
            return out.astype(np.uint16)
    out = out.astype(np.float32)
    if not np.all(np.isfinite(out)):
        raise ValueError("pixel values are not finite")
    return out


def _fov(ds, meta: dict) -> tuple[int, bool]:
    rot = ds.get("FieldOfViewRotation")
    rot = int(float(rot)) if rot not in (None, "") else 0
    flip = _text(ds, "FieldOfViewHorizontalFlip")
    if flip not in ("", "YES", "NO"):
        raise ValueError(f"Field of View Horizontal Flip {flip!r} is not YES or NO")
    if rot not in geo.ROTATIONS:
        raise ValueError(f"Field of View Rotation {rot} is not 0, 90, 180 or 270")
    meta["field_of_view"] = {"rotation_deg": rot, "horizontal_flip": flip == "YES"}
    hints = {k: str(ds.get(k)) for k in ("ImageRotation", "ImageHorizontalFlip") if ds.get(k) not in (None, "")}
    if hints:
        meta["presentation_hints"] = hints                 # display hints: never applied
    return rot, flip == "YES"


def _frame_time_s(ds, n: int) -> float | None:
    ft = _float(ds, "FrameTime")
    if ft:
        return ft / 1000.0
    vec = _floats(ds, "FrameTimeVector")
    if vec and len(vec) == n:
        return float(np.mean(vec[1:])) / 1000.0 if n > 1 else None
    rate = _float(ds, "CineRate")
    return 1.0 / rate if rate else None


def read_dicom_frames(path, cfg: Config, t_exposure: float) -> list[XRayImage]:
    """Read ``path`` as X-rays (one per frame used), the last exposed at ``t_exposure`` (the
    console's clock). Raises XRayImportError (with the path: show it, don't log it)."""
    import pydicom
    from pydicom.errors import BytesLengthException, InvalidDicomError

    try:
        size = os.stat(path).st_size
    except OSError as exc:
        raise XRayImportError(path, f"cannot read ({exc.strerror or exc})") from None
    if size > cfg.xray.dicom.max_file_bytes:
        raise XRayImportError(path, f"{size} bytes, over the {cfg.xray.dicom.max_file_bytes}-byte limit")
    warn: list[str] = []
    meta: dict = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            ds = pydicom.dcmread(path)
            if "PixelData" not in ds:
                raise ValueError("no pixel data (not an image)")
            up = _polarity(ds, cfg, meta)
            rot, flip = _fov(ds, meta)
            frames = [geo.undo_field_of_view(_convert(f, ds, up), rot, flip) for f in _frames(ds, cfg, warn)]
            sdd, spacing = _facts(ds, meta)            # element values are parsed lazily: inside
            frame_s = _frame_time_s(ds, len(frames)) if len(frames) > 1 else None
        except InvalidDicomError:
            raise XRayImportError(path, "not a DICOM file") from None
        except OSError as exc:
            raise XRayImportError(path, f"cannot read ({exc.strerror or exc})") from None
        except (ValueError, TypeError, KeyError, AttributeError, IndexError, EOFError, struct.error,
                BytesLengthException, NotImplementedError, RuntimeError, OverflowError) as exc:
            # pydicom's parsers and pixel handlers raise all of these on damaged files (fuzzed)
            msg = str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__
            msg = msg.replace(str(path), "<file>").replace(os.path.basename(str(path)), "<file>")
            raise XRayImportError(path, f"unusable DICOM ({msg})") from None
    if caught:
        warn.append(f"pydicom reported {len(caught)} problem(s) with the file's elements")
    h, w = frames[0].shape
    uv_spacing = geo.detector_spacing(spacing, rot) if spacing else None
    warn += geometry_warnings(cfg.carm, sdd, list(uv_spacing) if uv_spacing else None, w,
                              cfg.xray.geometry_tolerance)
    calibrated = cfg.carm.K_detector is not None              # a C-arm calibration supplies K
    from_file = (cfg.xray.dicom.intrinsics == "file" and not calibrated
                 and sdd is not None and uv_spacing is not None)
    if cfg.xray.dicom.intrinsics == "file" and not from_file and not calibrated:
        warn.append("no Imager Pixel Spacing / Distance Source to Detector in the file: K from the "
                    "configured C-arm (the image is assumed to span its detector)")
    meta["K_from"] = "file" if from_file else ("calibration" if calibrated else "carm")
    if len(frames) > 1 and frame_s is None:
        warn.append(f"{len(frames)} frames without a frame time: all taken at the file's exposure")
    tf = cfg.xray.image_to_detector
    out = []
    for i, f in enumerate(frames):
        K_base = geo.intrinsics_from_tags(sdd, uv_spacing, w, h) if from_file else None
        img, K, _ = into_detector(f, tf, cfg.carm, K_base=K_base)
        m = dict(meta, warnings=list(warn), frame=i, frames=len(frames))
        t = float(t_exposure) - (len(frames) - 1 - i) * (frame_s or 0.0)
        out.append(XRayImage(img, K, t, cfg.xray.exposure_s, "dicom", m))
    return out


def read_dicom(path, cfg: Config, t_exposure: float) -> XRayImage:
    """The last (or only) frame of :func:`read_dicom_frames`."""
    return read_dicom_frames(path, cfg, t_exposure)[-1]


def _facts(ds, meta: dict):
    """Geometry, provenance and (kept apart) patient identity into ``meta``; (sdd, spacing)."""
    sdd, spacing = _float(ds, "DistanceSourceToDetector"), _floats(ds, "ImagerPixelSpacing")
    if sdd is not None and sdd <= 0:
        sdd = None
    if sdd is not None:
        meta["sdd_mm"] = sdd
    if spacing is not None:
        meta["imager_pixel_spacing_mm"] = spacing
    a, b = _float(ds, "PositionerPrimaryAngle"), _float(ds, "PositionerSecondaryAngle")
    if a is not None and b is not None:
        meta["positioner_deg"] = [a, b]
    for key in _PROVENANCE:
        if ds.get(key) not in (None, ""):
            meta[key] = str(ds.get(key))
    meta["photometric"] = str(ds.PhotometricInterpretation)
    patient = {k: str(ds.get(kw)) for k, kw in (("name", "PatientName"), ("id", "PatientID"),
                                                  ("birth_date", "PatientBirthDate"))
               if ds.get(kw) not in (None, "")}
    if patient:
        meta["patient"] = PatientIdentity(patient)
    return sdd, spacing
