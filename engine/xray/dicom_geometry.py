"""What a DICOM X-ray's own tags say about its geometry: detector frame, intrinsics, polarity, angles.

DESIGN.md "X-ray images into the detector frame". Pure functions of tag values; no pydicom.

- **Detector frame**: (0018,7032) Field of View Rotation (0/90/180/270, clockwise) and
  (0018,7034) Field of View Horizontal Flip (applied after the rotation) describe how the
  stored pixels lie relative to the physical detector, seen from the X-ray source (its
  input surface). :func:`undo_field_of_view` turns the stored image back: flip first, then
  rotate counter-clockwise. Presentation-state tags (0070,0041/0042) are display hints and
  never reach this module.
- **Intrinsics**: (0018,1164) Imager Pixel Spacing (row spacing, column spacing, mm, at the
  detector) and (0018,1110) Distance Source to Detector give ``f = SDD / spacing`` for the
  stored image — binned (2×2: twice the spacing) or zoomed exports included; the principal
  point is the image centre (the XA model: the isocentre projects to the middle of the field
  of view, PS3.17 FFF.2.1.5.2).
- **Polarity** (:func:`grows_with_attenuation`): (0028,1041) Pixel Intensity Relationship Sign
  when present (−1: higher values = less beam intensity = more attenuation), else (0028,1040)
  Pixel Intensity Relationship LIN/LOG (XA, RF: proportional to beam intensity), else the
  display convention (a radiograph shows bone bright, a fluoroscopy monitor bone dark)
  through (0028,0004) MONOCHROME1/2 and (2050,0020) Presentation LUT Shape INVERSE.
- **Angles**: (0018,1510/1511) Positioner Primary/Secondary Angle as a beam direction in the
  patient frame (:func:`positioner_direction`), for a cross-check with the tracked C-arm.
"""

from __future__ import annotations

import numpy as np

ROTATIONS = (0, 90, 180, 270)


def undo_field_of_view(arr: np.ndarray, rotation_deg: int | None, flip: bool | None) -> np.ndarray:
    """The detector-frame image from a stored one (see the module docstring)."""
    a = np.asarray(arr)
    if flip:
        a = a[:, ::-1]
    rot = int(rotation_deg or 0)
    if rot not in ROTATIONS:
        raise ValueError(f"Field of View Rotation {rot} is not 0, 90, 180 or 270")
    if rot:
        a = np.rot90(a, k=rot // 90)           # counter-clockwise undoes the clockwise rotation
    return np.ascontiguousarray(a)


def detector_spacing(spacing_rc, rotation_deg: int | None) -> tuple[float, float]:
    """(u spacing, v spacing) in mm of the detector-frame image from the stored image's
    ImagerPixelSpacing (row spacing, column spacing): a 90° turn swaps them."""
    vals = [float(x) for x in spacing_rc]
    row, col = (vals[0], vals[0]) if len(vals) == 1 else (vals[0], vals[1])
    return (row, col) if int(rotation_deg or 0) in (90, 270) else (col, row)


def intrinsics_from_tags(sdd_mm: float, spacing_uv: tuple[float, float], width: int, height: int) -> np.ndarray:
    """``K`` of a detector-frame image of ``width`` × ``height`` pixels: ``f = SDD / spacing``
    per axis, principal point at the image centre."""
    if not (np.isfinite(sdd_mm) and sdd_mm > 0) or not all(np.isfinite(s) and s > 0 for s in spacing_uv):
        raise ValueError("source-to-detector distance and pixel spacing must be positive")
    return np.array([[sdd_mm / spacing_uv[0], 0.0, (width - 1) / 2.0],
                     [0.0, sdd_mm / spacing_uv[1], (height - 1) / 2.0],
                     [0.0, 0.0, 1.0]])


def grows_with_attenuation(photometric: str, sign: int | None = None, relationship: str | None = None,
                           presentation_lut: str | None = None, modality: str | None = None) -> tuple[bool, str]:
    """Whether larger stored values (after the Modality LUT) mean more attenuation, and which
    tag said so (the order of the module docstring). A fluoroscopy image for display (XA/RF
    with relationship DISP) is taken as its monitor shows it: bone dark."""
    if sign in (1, -1):
        return sign == -1, f"Pixel Intensity Relationship Sign {sign:+d}"
    rel = (relationship or "").strip().upper()
    if rel in ("LIN", "LOG"):
        return False, f"Pixel Intensity Relationship {rel} (proportional to beam intensity)"
    fluoro = (modality or "").strip().upper() in ("XA", "RF")
    bright = (photometric.strip().upper() == "MONOCHROME2") != fluoro
    how = "fluoroscopy convention: bone dark" if fluoro else "radiograph convention: bone bright"
    if (presentation_lut or "").strip().upper() == "INVERSE":
        return not bright, f"{photometric} with Presentation LUT Shape INVERSE ({how} as displayed)"
    return bright, f"{photometric} ({how} as displayed)"


def positioner_direction(primary_deg: float, secondary_deg: float) -> np.ndarray:
    """Unit vector (patient LPS, supine reference) from the isocentre toward the detector
    for Positioner Primary (LAO +, RAO −) and Secondary (cranial +, caudal −) angles
    (PS3.3 C.8.7.5.1.2): 0/0 is the detector anterior to the patient's chest."""
    a, b = np.deg2rad(primary_deg), np.deg2rad(secondary_deg)
    return np.array([np.sin(a) * np.cos(b), -np.cos(a) * np.cos(b), np.sin(b)])


def angle_between_deg(a, b) -> float:
    """Angle in degrees between two directions."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
