"""NIfTI CT reading and writing (nibabel); NIfTI's RAS world is converted to/from LPS.

The affine is the one nibabel chooses (``img.affine``: sform if its code is set, else
qform if its code is set, else nibabel's pixdim fallback; ``meta["affine_source"]`` says
which). Scale slope/intercept are applied. Spatial units in metres or microns are
converted to mm.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from engine.ct.io_common import RAS_TO_LPS, make_volume, squeeze_to_3d, to_hu_dtype, translating
from engine.ct.io_size import check_compressed, check_raw, check_voxel_count, declared_voxels
from engine.ct.plausibility import Stored, check_ct
from engine.ct.volume import SHEAR_TOL, CTLoadError, Volume

_UNIT_TO_MM = {"mm": 1.0, "unknown": 1.0, "meter": 1000.0, "micron": 1e-3}
_HEADER_PROBLEM_LEVEL = 30        # nibabel's WARNING: a field it would have to fix


def _affine_source(header) -> str:
    """Which of the header's transforms nibabel's ``img.affine`` came from."""
    if int(header["sform_code"]) > 0:
        return "sform"
    if int(header["qform_code"]) > 0:
        return "qform"
    return "fallback"


def _check_header(path: Path) -> None:
    """Refuse a header that nibabel would have to repair: its own checks at WARNING level or
    worse (a wrong sizeof_hdr, negative pixdim, a bad magic). nibabel fixes such fields
    silently and reads on; a header that needs fixing is corrupt, so its numbers are not
    trusted here. Unparseable bytes are left for ``nib.load`` to refuse."""
    import gzip

    import nibabel as nib
    from nibabel.batteryrunners import BatteryRunner

    try:
        opener = gzip.open if str(path).lower().endswith(".gz") else open
        with opener(path, "rb") as fh:
            raw = fh.read(540)
        sizes = {int.from_bytes(raw[:4], order) for order in ("little", "big")}
        klass = nib.Nifti2Header if 540 in sizes else nib.Nifti1Header
        header = klass(raw[: klass.sizeof_hdr], check=False)
        reports = BatteryRunner(klass._get_checks()).check_only(header)
    except Exception:                # not parseable at all: nib.load says why, translated
        return
    worst = max(reports, key=lambda r: r.problem_level, default=None)
    if worst is not None and worst.problem_level >= _HEADER_PROBLEM_LEVEL:
        raise CTLoadError(path, f"corrupt NIfTI header: {worst.problem_msg}")
    # NaN (or 0) is the usual "no scaling"; an infinite slope or intercept is a broken header,
    # which nibabel would also read as "no scaling", silently changing every value.
    for field in ("scl_slope", "scl_inter"):
        value = float(header[field]) if field in header else 0.0
        if np.isinf(value):
            raise CTLoadError(path, f"corrupt NIfTI header: {field} is {value:g}")


def _check_declared_size(path: Path, proxy) -> None:
    """The header's promise (offset + voxels x bytes) against what the file holds, before
    nibabel allocates anything (``io_size``)."""
    declared = declared_voxels(path, proxy.shape) * np.dtype(proxy.dtype).itemsize
    if str(path).lower().endswith(".gz"):
        check_compressed(path, path, 0, int(proxy.offset) + declared, "gzip")
    else:
        check_raw(path, path, int(proxy.offset), declared)
    check_voxel_count(path, proxy.shape)


def load_nifti(path: Path, allow_non_ct: bool = False) -> Volume:
    """Read a .nii / .nii.gz CT into a Volume (HU, voxel -> LPS mm); ``allow_non_ct`` skips
    the CT plausibility rules (``engine.ct.plausibility``), never the safety ones."""
    import nibabel as nib

    _check_header(path)
    with translating(path, "unreadable NIfTI file: corrupt, truncated or not NIfTI"):
        img = nib.load(str(path))
        header = img.header
        raw_dtype = np.dtype(img.get_data_dtype())
        shape = tuple(int(n) for n in img.shape)
        affine_ras = np.array(img.affine, dtype=np.float64)
        unit = header.get_xyzt_units()[0] if hasattr(header, "get_xyzt_units") else "unknown"
        source = _affine_source(header) if "sform_code" in header else "fallback"
        proxy = img.dataobj
        slope, inter = float(getattr(proxy, "slope", 1.0)), float(getattr(proxy, "inter", 0.0))
    if raw_dtype.kind not in "iuf":
        raise CTLoadError(path, f"not a CT: NIfTI samples of type {raw_dtype} (RGB or complex?)")
    if len(shape) < 3 or any(n != 1 for n in shape[3:]):
        raise CTLoadError(path, f"wrong dimensionality: need a 3D volume, got shape {shape}")
    _check_declared_size(path, proxy)
    with translating(path, "corrupt or truncated NIfTI data"):
        # dataobj applies scl_slope / scl_inter (as get_fdata does) without forcing float64.
        data = np.asanyarray(img.dataobj)
    data = squeeze_to_3d(path, np.asarray(data))
    check_ct(path, data, Stored(raw_dtype, rescaled=(slope, inter) != (1.0, 0.0)), allow_non_ct)
    scale = _UNIT_TO_MM.get(unit, 1.0)
    affine_ras[:3, :] *= scale
    affine = RAS_TO_LPS @ affine_ras
    meta = {"format": "nifti", "path": str(path), "affine_source": source}
    return make_volume(path, to_hu_dtype(data), affine, meta)


def save_nifti(volume: Volume, path) -> Path:
    """Write ``volume`` as NIfTI-1 (.nii or .nii.gz): LPS -> RAS affine in sform and qform.

    Samples are written as int16 when the Volume holds int16, float32 otherwise (no
    scaling). Both transforms carry code 1 (scanner); a sheared affine goes into the
    sform only (qform code 0), since a qform cannot hold shear. Returns the path.
    """
    import nibabel as nib

    path = Path(path)
    name = path.name.lower()
    if not (name.endswith(".nii") or name.endswith(".nii.gz")):
        raise ValueError(f"save_nifti: path must end in .nii or .nii.gz, not {path.name}")
    hu = np.asarray(volume.hu)
    hu = hu if hu.dtype == np.int16 else hu.astype(np.float32, copy=False)
    affine_ras = RAS_TO_LPS @ np.asarray(volume.affine, dtype=np.float64)
    img = nib.Nifti1Image(hu, affine_ras)
    header = img.header
    header.set_data_dtype(hu.dtype)
    header.set_xyzt_units("mm")
    img.set_sform(affine_ras, code=1)
    if volume.shear() <= SHEAR_TOL:
        img.set_qform(affine_ras, code=1)
    else:
        img.set_qform(None, code=0)
    header.set_slope_inter(1.0, 0.0)
    nib.save(img, str(path))
    return path
