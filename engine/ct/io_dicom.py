"""DICOM CT series reading (pydicom): one folder, one series, slices sorted along the normal.

Index mapping: ``i`` = column index (along ImageOrientationPatient's row direction cosine,
step PixelSpacing[1]), ``j`` = row index (along its column direction cosine, step
PixelSpacing[0]), ``k`` = slice, increasing along the normal ``row x col``; so
``hu[:, :, k]`` is slice k's ``pixel_array.T``. Slices are ordered by position along the
normal, never by file name or InstanceNumber. The affine's origin is the first pixel's
centre (ImagePositionPatient) of the slice lowest along the normal; its k column is
(last - first position) / (n - 1). RescaleSlope / RescaleIntercept are applied per slice;
PixelPaddingValue is not treated specially (padding like -3024 HU reads as air to a DRR).

Files without the DICOM preamble ("DICM" at byte 128; e.g. stray text, raw ACR-NEMA) and
DICOMDIR files are skipped and counted (``meta["skipped_files"]``); subfolders are not
read. Anything else wrong refuses the whole series.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.ct.io_common import make_volume, to_hu_dtype, translating
from engine.ct.io_size import check_voxel_count
from engine.ct.plausibility import Stored, check_ct, check_modality
from engine.ct.volume import SHEAR_TOL, CTLoadError, PatientIdentity, Volume

ORIENT_TOL = 1e-4       # IOP components: equal across slices, unit and orthogonal
SPACING_TOL_MM = 1e-3   # PixelSpacing equal across slices
DUPLICATE_TOL_MM = 0.01  # two slices closer than this along the normal are duplicates
# A slice may sit this far (mm) from the uniform grid: max(floor, fraction of the spacing).
GRID_TOL_FLOOR_MM, GRID_TOL_FRACTION = 0.01, 0.01
_DICOMDIR_UID = "1.2.840.10008.1.3.10"


def _has_preamble(f: Path) -> bool:
    with open(f, "rb") as fh:
        head = fh.read(132)
    return len(head) == 132 and head[128:132] == b"DICM"


@dataclass(frozen=True)
class _Slice:
    """What we use of one file's header, as plain values (None where absent or empty)."""

    file: Path
    series_uid: str | None
    modality: str | None
    description: str
    iop: np.ndarray | None       # (6,) row then column direction cosines
    position: np.ndarray | None  # (3,) LPS mm, centre of the first pixel
    spacing: np.ndarray | None   # (2,) mm: between rows, between columns
    rows: int | None
    cols: int | None
    frames: int
    samples: int
    bits: int | None
    pixel_bytes: int | None      # PixelData's declared length; None: absent or encapsulated
    pixel_tell: int | None       # file offset where that value starts
    has_pixels: bool
    compressed: bool
    patient: dict


def _vec(ds, attr: str, n: int) -> np.ndarray | None:
    value = ds.get(attr)
    if value is None or value == "" or (hasattr(value, "__len__") and len(value) == 0):
        return None
    vec = np.atleast_1d(np.asarray(value, dtype=np.float64))
    if vec.size != n or not np.all(np.isfinite(vec)):
        raise ValueError(f"{attr} must hold {n} finite numbers")
    return vec


def _header(ds, f: Path) -> _Slice:
    """Extract the header facts; pydicom converts values lazily, so this may raise."""
    def num(attr, default=None):
        value = ds.get(attr)
        return default if value is None or value == "" else int(value)

    patient = {key: str(ds.get(attr)) for key, attr in (("name", "PatientName"),
                                                        ("id", "PatientID"))
               if ds.get(attr) not in (None, "")}
    uid = ds.get("SeriesInstanceUID")
    raw = ds.get_item(0x7FE00010, keep_deferred=True)     # PixelData, not read (deferred)
    length = getattr(raw, "length", None)
    defined = raw is not None and length is not None and length != 0xFFFFFFFF
    tell = getattr(raw, "value_tell", None)
    syntax = getattr(ds.file_meta, "TransferSyntaxUID", None)
    return _Slice(file=f, series_uid=str(uid) if uid else None,
                  modality=str(ds.get("Modality") or "") or None,
                  description=str(ds.get("SeriesDescription") or "").strip(),
                  iop=_vec(ds, "ImageOrientationPatient", 6),
                  position=_vec(ds, "ImagePositionPatient", 3),
                  spacing=_vec(ds, "PixelSpacing", 2), rows=num("Rows"), cols=num("Columns"),
                  frames=num("NumberOfFrames", 1), samples=num("SamplesPerPixel", 1),
                  bits=num("BitsAllocated"), pixel_bytes=length if defined else None,
                  pixel_tell=tell if defined else None,
                  has_pixels=raw is not None,
                  compressed=bool(syntax is not None and syntax.is_compressed), patient=patient)


def _scan(folder: Path) -> tuple[dict[str, list[_Slice]], int]:
    """Headers of the folder's DICOM files grouped by SeriesInstanceUID, and the skip count."""
    import pydicom

    series: dict[str, list[_Slice]] = {}
    skipped = 0
    for f in sorted(p for p in folder.iterdir() if p.is_file()):
        if not _has_preamble(f):
            skipped += 1
            continue
        with translating(folder, f"corrupt or truncated DICOM file {f.name}"):
            # Large values (the pixels) are deferred: their declared lengths are checked
            # against the file before any pixel buffer exists.
            ds = pydicom.dcmread(f, defer_size=4096)
            sop = str(getattr(ds.file_meta, "MediaStorageSOPClassUID", ""))
            if sop == _DICOMDIR_UID or f.name.upper() == "DICOMDIR":
                skipped += 1
                continue
            sl = _header(ds, f)
        if sl.series_uid is None:
            raise CTLoadError(folder, f"truncated or incomplete DICOM file {f.name} "
                                      "(no SeriesInstanceUID)")
        series.setdefault(sl.series_uid, []).append(sl)
    return series, skipped


def _describe(uid: str, slices: list[_Slice]) -> str:
    s = slices[0]
    desc = f", '{s.description}'" if s.description else ""
    return f"{uid} ({s.modality or '?'}, {len(slices)} files{desc})"


def _check_pixel_size(folder: Path, s: _Slice) -> None:
    """The slice's declared pixels (rows x cols x bits) against the PixelData it holds."""
    if not s.has_pixels:
        raise CTLoadError(folder, f"missing pixel data in {s.file.name} (truncated file?)")
    if s.compressed or s.pixel_bytes is None or s.bits is None:
        return                      # encapsulated: the decoder checks the decoded size
    declared = s.rows * s.cols * s.samples * s.frames * ((s.bits + 7) // 8)
    room = s.file.stat().st_size - s.pixel_tell if s.pixel_tell is not None else s.pixel_bytes
    held = max(0, min(s.pixel_bytes, room))
    if held < declared:
        raise CTLoadError(folder, f"{s.file.name}: header declares {declared} bytes of pixels "
                                  f"({s.rows} x {s.cols} x {s.bits} bit) but the file holds "
                                  f"{held}: truncated file or a corrupt header")


def _check_slices(folder: Path, slices: list[_Slice],
                  allow_non_ct: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Common IOP (6,) and PixelSpacing (2,), and each slice's position (n, 3); refuse mismatch."""
    for s in slices:
        if not allow_non_ct:
            check_modality(folder, s.modality, s.file.name)
        missing = [name for name, v in (("ImagePositionPatient", s.position),
                                        ("ImageOrientationPatient", s.iop),
                                        ("PixelSpacing", s.spacing), ("Rows", s.rows),
                                        ("Columns", s.cols)) if v is None]
        if missing:
            raise CTLoadError(folder, f"slice {s.file.name} lacks {', '.join(missing)} "
                                      "(truncated or not an image?)")
        if s.rows <= 0 or s.cols <= 0:
            raise CTLoadError(folder, f"slice {s.file.name} has {s.rows} x {s.cols} pixels")
        if s.frames > 1:
            raise CTLoadError(folder, f"multi-frame (enhanced) DICOM {s.file.name} is not "
                                      "supported yet")
        if s.samples != 1:
            raise CTLoadError(folder, f"not a CT: {s.file.name} has colour pixels")
        _check_pixel_size(folder, s)
    iop = np.array([s.iop for s in slices])
    spacing = np.array([s.spacing for s in slices])
    shapes = {(s.rows, s.cols) for s in slices}
    if np.abs(iop - iop[0]).max() > ORIENT_TOL:
        raise CTLoadError(folder, "slices differ in orientation (ImageOrientationPatient)")
    if len(shapes) > 1:
        raise CTLoadError(folder, f"slices differ in pixel shape: {sorted(shapes)} (rows, cols)")
    if np.abs(spacing - spacing[0]).max() > SPACING_TOL_MM:
        raise CTLoadError(folder, "slices differ in PixelSpacing")
    if not np.all(spacing[0] > 0):
        raise CTLoadError(folder, f"invalid PixelSpacing {spacing[0].tolist()}")
    return iop[0], spacing[0], np.array([s.position for s in slices])


def _grid(folder: Path, iop: np.ndarray, spacing: np.ndarray, pos: np.ndarray):
    """Sort slices along the normal; return (order, 4x4 affine); refuse gaps, dupes, tilt."""
    r, c = iop[:3], iop[3:]
    if (abs(np.linalg.norm(r) - 1) > ORIENT_TOL or abs(np.linalg.norm(c) - 1) > ORIENT_TOL
            or abs(r @ c) > ORIENT_TOL):
        raise CTLoadError(folder, "ImageOrientationPatient rows/columns are not orthonormal "
                                  "(sheared grid); resampling is not supported yet")
    r, c = r / np.linalg.norm(r), c / np.linalg.norm(c)
    normal = np.cross(r, c)
    normal /= np.linalg.norm(normal)
    s = pos @ normal
    order = np.argsort(s, kind="stable")
    pos, s = pos[order], s[order]
    n = len(s)
    if n < 2:
        raise CTLoadError(folder, "wrong dimensionality: the series has one slice; a CT "
                                  "volume needs at least 2")
    gaps = np.diff(s)
    if gaps.min() < DUPLICATE_TOL_MM:
        at = float(s[1:][gaps.argmin()])
        raise CTLoadError(folder, f"duplicate slice positions ({at:.2f} mm along the normal); "
                                  "two acquisitions in one series?")
    step = (pos[-1] - pos[0]) / (n - 1)
    ideal = pos[0] + np.arange(n)[:, None] * step
    tol = max(GRID_TOL_FLOOR_MM, GRID_TOL_FRACTION * float(np.linalg.norm(step)))
    if np.linalg.norm(pos - ideal, axis=1).max() > tol:
        raise CTLoadError(folder, f"inconsistent slice spacing ({gaps.min():.3g}.."
                                  f"{gaps.max():.3g} mm between slices): missing slice or "
                                  "uneven spacing")
    sin_tilt = float(np.linalg.norm(np.cross(step / np.linalg.norm(step), normal)))
    if sin_tilt > SHEAR_TOL:
        tilt = math.degrees(math.asin(min(1.0, sin_tilt)))
        raise CTLoadError(folder, f"sheared grid: slice positions run {tilt:.3g} deg off the "
                                  "slice normal (gantry tilt?); resampling is not supported yet")
    affine = np.eye(4)
    # PixelSpacing = (between rows, between columns): i steps along r by the column spacing.
    affine[:3, 0] = r * spacing[1]
    affine[:3, 1] = c * spacing[0]
    affine[:3, 2] = step
    affine[:3, 3] = pos[0]
    return order, affine


def _number(ds, attr: str, default: float) -> float:
    value = ds.get(attr)
    return default if value is None or value == "" else float(value)


def _read_pixels(folder: Path, files: list[Path], rows: int, cols: int) -> tuple[np.ndarray, Stored]:
    """HU (cols, rows, n) float32: RescaleSlope / RescaleIntercept applied per slice; and how
    the samples were stored (dtype, whether any slice was rescaled)."""
    import pydicom

    check_voxel_count(folder, (cols, rows, len(files)))
    hu = np.empty((cols, rows, len(files)), dtype=np.float32)
    dtype, rescaled = None, False
    for k, f in enumerate(files):
        with translating(folder, f"corrupt or truncated DICOM file {f.name}"):
            ds = pydicom.dcmread(f)
        if "PixelData" not in ds:
            raise CTLoadError(folder, f"missing pixel data in {f.name} (truncated file?)")
        with translating(folder, f"truncated or undecodable pixel data in {f.name}"):
            px = ds.pixel_array
            slope, inter = _number(ds, "RescaleSlope", 1.0), _number(ds, "RescaleIntercept", 0.0)
        if px.shape != (rows, cols):
            raise CTLoadError(folder, f"pixel data of {f.name} has shape {px.shape}, "
                                      f"header says {(rows, cols)}")
        hu[:, :, k] = (px.astype(np.float64) * slope + inter).T
        dtype = px.dtype if dtype is None else np.promote_types(dtype, px.dtype)
        rescaled = rescaled or (slope, inter) != (1.0, 0.0)
    return hu, Stored(np.dtype(dtype), rescaled=rescaled)


def load_dicom_series(folder: Path, allow_non_ct: bool = False) -> Volume:
    """Read the single CT series in ``folder`` into a Volume (HU, voxel -> LPS mm);
    ``allow_non_ct`` skips the CT plausibility rules (Modality included), never the others."""
    series, skipped = _scan(folder)
    if not series:
        raise CTLoadError(folder, f"no DICOM files in folder ({skipped} other files skipped)")
    if len(series) > 1:
        listed = "; ".join(_describe(u, items) for u, items in list(series.items())[:5])
        more = " ..." if len(series) > 5 else ""
        raise CTLoadError(folder, f"{len(series)} DICOM series in one folder, need exactly one: "
                                  f"{listed}{more}")
    uid, slices = next(iter(series.items()))
    iop, spacing, pos = _check_slices(folder, slices, allow_non_ct)
    order, affine = _grid(folder, iop, spacing, pos)
    first = slices[order[0]]
    hu, stored = _read_pixels(folder, [slices[i].file for i in order], first.rows, first.cols)
    modality = first.modality
    check_ct(folder, hu, Stored(stored.dtype, stored.rescaled, modality), allow_non_ct)
    meta = {"format": "dicom", "path": str(folder), "series_uid": uid, "n_slices": len(slices),
            "skipped_files": skipped}
    if first.patient:
        meta["patient"] = PatientIdentity(first.patient)
    return make_volume(folder, to_hu_dtype(hu), affine, meta)
