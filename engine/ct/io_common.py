"""Helpers shared by the CT loaders: library-error translation, dimensionality, dtype, and
building the Volume (shear and spacing refused). The sample rules live in ``plausibility``.

Every function here raises ``CTLoadError(path, reason)`` with a one-line reason; none logs.
"""

from __future__ import annotations

import math
from contextlib import contextmanager

import numpy as np

from engine.ct.plausibility import check_spacing
from engine.ct.volume import SHEAR_TOL, CTLoadError, Volume

# RAS <-> LPS: flip x and y (the same matrix both ways).
RAS_TO_LPS = np.diag([-1.0, -1.0, 1.0, 1.0])


def one_line(exc: BaseException, limit: int = 200) -> str:
    """An exception as ``Type: message`` on one line, at most ``limit`` characters."""
    text = " ".join(str(exc).split())
    text = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


@contextmanager
def translating(path, what: str):
    """Turn any exception the block raises into ``CTLoadError(path, "<what> (<error>)")``.

    Wrap library calls only (nibabel, pynrrd, pydicom), never our own logic, so our
    bugs still surface as themselves.
    """
    try:
        yield
    except CTLoadError:
        raise
    # The single translation point: nibabel, pynrrd and pydicom raise many unrelated
    # types on bad files (ImageFileError, NRRDError, EOFError, zlib.error, OSError,
    # ValueError, KeyError, struct.error, ...); all of them mean "unreadable file".
    except Exception as exc:
        raise CTLoadError(path, f"{what} ({one_line(exc)})") from exc


def squeeze_to_3d(path, data: np.ndarray) -> np.ndarray:
    """Drop trailing singleton axes beyond the third; refuse anything that is not 3D then."""
    shape = data.shape
    while data.ndim > 3 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise CTLoadError(path, f"wrong dimensionality: need a 3D volume, got shape {shape}")
    if min(data.shape) < 1:
        raise CTLoadError(path, f"empty volume: shape {shape}")
    return data


def to_hu_dtype(data: np.ndarray) -> np.ndarray:
    """int16 when every sample is an integer in int16 range, float32 otherwise."""
    info = np.iinfo(np.int16)
    lo, hi = float(data.min()), float(data.max())
    if lo >= info.min and hi <= info.max:
        if data.dtype.kind in "iu":
            return data.astype(np.int16, copy=False)
        if np.array_equal(data, np.round(data)):
            return data.astype(np.int16)
    return data.astype(np.float32, copy=False)


def axes_off_orthogonal_deg(volume: Volume) -> float:
    """How far (degrees) the most sheared pair of voxel axes is from 90 degrees."""
    return math.degrees(math.asin(min(1.0, volume.shear())))


def make_volume(path, hu: np.ndarray, affine: np.ndarray, meta: dict) -> Volume:
    """Build the Volume, refusing implausible spacing and a sheared voxel grid (resampling
    is not supported yet)."""
    affine = np.asarray(affine, dtype=np.float64)
    if affine.shape == (4, 4) and np.all(np.isfinite(affine)):
        check_spacing(path, np.linalg.norm(affine[:3, :3], axis=0))
    try:
        vol = Volume(hu=hu, affine=affine, meta=meta)
    except ValueError as exc:  # singular or non-finite geometry from the file
        raise CTLoadError(path, f"invalid geometry: {exc}") from exc
    if vol.shear() > SHEAR_TOL:
        raise CTLoadError(path, f"sheared voxel grid (axes {axes_off_orthogonal_deg(vol):.3g} deg "
                                "from orthogonal); resampling is not supported yet")
    return vol
