"""The CT volume: HU samples indexed ``[i, j, k]`` plus the affine (i, j, k, 1) -> LPS mm."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np


class CTLoadError(Exception):
    """A CT that cannot be used; carries the path and a one-line reason."""

    def __init__(self, path, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


SHEAR_TOL = 1e-4


class PatientIdentity(dict):
    """Patient name / ID read from a source file (``meta["patient"]``); never log it.

    A plain dict whose ``repr`` / ``str`` are redacted, so printing a Volume or its meta
    (e.g. in a log line or a traceback) cannot leak identity; read the keys explicitly.
    """

    def __repr__(self) -> str:
        return "PatientIdentity(<redacted>)"

    __str__ = __repr__


@dataclass(frozen=True, eq=False)
class Volume:
    """A CT in the pre-operative frame ``Pre`` (DICOM patient coordinates, LPS, mm).

    ``hu``: 3D array of Hounsfield units (float32 or int16), indexed ``[i, j, k]``.
    ``affine``: 4x4 mapping voxel index ``(i, j, k, 1)`` to LPS mm (voxel centres).
    ``meta``: free-form facts about the source (format, path, patient identity if present).
    """

    hu: np.ndarray
    affine: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        hu = np.asarray(self.hu)
        if hu.ndim != 3 or min(hu.shape) < 1:
            raise ValueError(f"Volume: hu must be a non-empty 3D array, got shape {hu.shape}")
        aff = np.array(self.affine, dtype=np.float64)
        if aff.shape != (4, 4) or not np.all(np.isfinite(aff)):
            raise ValueError("Volume: affine must be a finite 4x4 matrix")
        if np.abs(aff[3] - [0, 0, 0, 1]).max() > 1e-9:
            raise ValueError("Volume: affine's last row must be 0 0 0 1")
        if abs(np.linalg.det(aff[:3, :3])) < 1e-9:
            raise ValueError("Volume: affine is singular")
        aff.setflags(write=False)
        object.__setattr__(self, "hu", hu)
        object.__setattr__(self, "affine", aff)

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(n) for n in self.hu.shape)

    @property
    def spacing(self) -> np.ndarray:
        """Voxel size along i, j, k in mm."""
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    @property
    def direction(self) -> np.ndarray:
        """Unit columns: the LPS directions of the i, j, k axes."""
        return self.affine[:3, :3] / self.spacing

    def shear(self) -> float:
        """Largest |cos| between two voxel axes (0 for an orthogonal grid)."""
        d = self.direction
        g = np.abs(d.T @ d - np.eye(3))
        return float(g.max())

    def index_to_lps(self, ijk) -> np.ndarray:
        ijk = np.asarray(ijk, dtype=np.float64)
        return ijk @ self.affine[:3, :3].T + self.affine[:3, 3]

    def lps_to_index(self, xyz) -> np.ndarray:
        inv = np.linalg.inv(self.affine)
        xyz = np.asarray(xyz, dtype=np.float64)
        return xyz @ inv[:3, :3].T + inv[:3, 3]

    def corners_lps(self) -> np.ndarray:
        """The 8 corners of the voxel-centre grid in LPS mm."""
        n = np.array(self.shape) - 1
        c = np.array([[a, b, d] for a in (0, n[0]) for b in (0, n[1]) for d in (0, n[2])], float)
        return self.index_to_lps(c)

    def center_lps(self) -> np.ndarray:
        return self.index_to_lps((np.array(self.shape) - 1) / 2.0)

    def sample_hu(self, xyz, outside: float = -1000.0) -> np.ndarray:
        """Trilinear HU at LPS points (N, 3); ``outside`` beyond the grid."""
        from scipy.ndimage import map_coordinates

        ijk = self.lps_to_index(np.atleast_2d(xyz))
        return map_coordinates(self.hu.astype(np.float32, copy=False), ijk.T, order=1,
                               mode="constant", cval=outside)

    def content_hash(self) -> str:
        """SHA-256 of the samples (C order) and the affine, for the session's provenance
        record and the assessment's cache key; computed once per Volume. Slab by slab, so a
        Fortran-ordered array (as nibabel returns) is not copied whole."""
        cached = self.__dict__.get("_content_hash")
        if cached is None:
            h = hashlib.sha256()
            hu = np.asarray(self.hu)
            if hu.flags.c_contiguous:
                h.update(memoryview(hu).cast("B"))
            else:
                for i in range(hu.shape[0]):
                    h.update(memoryview(np.ascontiguousarray(hu[i])).cast("B"))
            h.update(np.ascontiguousarray(self.affine).tobytes())
            cached = h.hexdigest()
            object.__setattr__(self, "_content_hash", cached)
        return cached
