"""Load a CT (NIfTI, NRRD, DICOM series folder) into a Volume in LPS mm; save NIfTI.

What callers must know:
- Frame: every loader returns ``Volume.affine`` mapping voxel index ``(i, j, k, 1)`` to
  DICOM patient coordinates (LPS, mm; voxel centres). NIfTI's RAS and NRRD's RAS/LAS are
  converted. DICOM: ``i`` = column, ``j`` = row, ``k`` = slice (see ``io_dicom``).
- Samples: HU as int16 when every value is an integer in int16 range (the usual CT),
  else float32. Rescale slope/intercept are already applied.
- ``meta``: "format" ("nifti" | "nrrd" | "dicom") and "path"; DICOM adds "series_uid",
  "n_slices", "skipped_files" and, when present, ``meta["patient"]`` (name, id), which
  must never be logged (its repr is redacted).
- Every refusal is ``CTLoadError(path, reason)`` with a one-line reason: missing file,
  unknown extension, unreadable/truncated file, a header declaring more data than the file
  holds (refused before anything is allocated: ``io_size``), wrong dimensionality, NaN,
  implausible spacing, not a CT (the documented rules of ``plausibility``; config
  ``ct.allow_non_ct: true`` lifts the CT-plausibility tier for research data), a sheared
  grid (no resampling yet).
"""

from __future__ import annotations

import logging
from pathlib import Path

from engine.ct.io_dicom import load_dicom_series
from engine.ct.io_nifti import load_nifti, save_nifti
from engine.ct.io_nrrd import load_nrrd
from engine.ct.volume import CTLoadError, Volume

__all__ = ["CTLoadError", "detect_format", "load_ct", "save_nifti"]

log = logging.getLogger(__name__)

_EXTENSIONS = {".nii": "nifti", ".nii.gz": "nifti", ".nrrd": "nrrd", ".nhdr": "nrrd"}


def detect_format(path) -> str:
    """"nifti", "nrrd" or "dicom" for ``path`` (by extension; a folder is a DICOM series)."""
    path = Path(path)
    if not path.exists():
        raise CTLoadError(path, "file not found")
    if path.is_dir():
        return "dicom"
    if path.stat().st_size == 0:
        raise CTLoadError(path, "empty file (0 bytes)")
    name = path.name.lower()
    for ext, fmt in sorted(_EXTENSIONS.items(), key=lambda e: -len(e[0])):
        if name.endswith(ext):
            return fmt
    if name.endswith(".dcm") or name == "dicomdir":
        raise CTLoadError(path, "a single DICOM file: pass the folder that holds the series")
    raise CTLoadError(path, f"unknown CT file type '{path.suffix or path.name}' (expected "
                            ".nii, .nii.gz, .nrrd, .nhdr or a DICOM series folder)")


def load_ct(path, nrrd_space: str | None = None, allow_non_ct: bool = False) -> Volume:
    """Read the CT at ``path`` (file or DICOM folder) as HU + voxel -> LPS mm affine.

    ``nrrd_space`` ("LPS", "RAS", "LAS" or the full NRRD names) is used only for an NRRD
    file that has no ``space`` field of its own. ``allow_non_ct`` (config
    ``ct.allow_non_ct``) skips the CT plausibility rules, never the safety ones
    (``engine.ct.plausibility``). Any thread may call this; it does I/O.
    """
    path = Path(path)
    fmt = detect_format(path)
    if fmt == "nifti":
        vol = load_nifti(path, allow_non_ct=allow_non_ct)
    elif fmt == "nrrd":
        vol = load_nrrd(path, nrrd_space=nrrd_space, allow_non_ct=allow_non_ct)
    else:
        vol = load_dicom_series(path, allow_non_ct=allow_non_ct)
    # Never log meta["patient"]; shape and spacing are all a log needs.
    log.info("loaded CT (%s): shape %s, spacing %s mm, dtype %s", fmt, vol.shape,
             ", ".join(f"{s:.3g}" for s in vol.spacing), vol.hu.dtype)
    return vol
