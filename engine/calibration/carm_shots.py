"""Read a ``calibrate-carm --shots DIR`` folder (DESIGN.md, "CLI contract").

``DIR/phantom.json``: ``{"K": 3x3, "spheres_mm": [[x, y, z] x N] (Cali frame),
"sphere_diameter_mm": d}`` and optionally ``"fov_circle_px": [cx, cy, r]`` (else found in each
image); per shot ``NN.png`` (8 or 16 bit, grey, already in the detector frame) and ``NN.json``
(``{"T_S_Cali": 4x4, "T_S_C": 4x4}``). Every problem is a CalibrationError naming the file.
Any thread (file I/O).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.calibration import CalibrationError, read_json
from engine.calibration.carm import CalibrationPhantom
from engine.geometry import GeometryError, RigidTransform, validate_intrinsics

MAX_SHOTS = 200


@dataclass(frozen=True, eq=False)
class ShotsFolder:
    """The phantom, ``K`` and the shots ``(name, image, T_S_Cali, T_S_C)`` of a folder, with
    the SHA-256 over every file read (the calibration's provenance)."""

    phantom: CalibrationPhantom
    K: np.ndarray
    fov: object
    shots: list
    sha256: str


def _pose(d: dict, key: str, path: Path) -> RigidTransform:
    if key not in d:
        raise CalibrationError(path, f"missing {key!r} (a 4x4 matrix)")
    try:
        return RigidTransform.from_matrix(d[key], what=key, tol=1e-4)
    except GeometryError as exc:
        raise CalibrationError(path, str(exc)) from None


def read_phantom(path: Path) -> tuple[CalibrationPhantom, np.ndarray, object]:
    """``phantom.json``: (phantom, K, fov) with fov "auto" unless the file gives a circle."""
    d = read_json(path)
    for k in ("K", "spheres_mm", "sphere_diameter_mm"):
        if k not in d:
            raise CalibrationError(path, f"missing {k!r}")
    try:
        K = validate_intrinsics(d["K"])
        ph = CalibrationPhantom(np.asarray(d["spheres_mm"], dtype=np.float64), float(d["sphere_diameter_mm"]))
    except (GeometryError, TypeError, ValueError) as exc:
        reason = exc.reason if isinstance(exc, CalibrationError) else str(exc)
        raise CalibrationError(path, reason) from None
    fov = d.get("fov_circle_px", "auto")
    if fov != "auto":
        ok = isinstance(fov, list) and len(fov) == 3 and all(isinstance(v, (int, float)) for v in fov)
        if not ok or not fov[2] > 0:
            raise CalibrationError(path, f"fov_circle_px must be [cx, cy, r] with r > 0, got {fov!r}")
        fov = tuple(float(v) for v in fov)
    return ph, K, fov


def read_image(path: Path) -> np.ndarray:
    """An 8- or 16-bit PNG as stored (no scaling); colour PNGs are averaged to grey."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CalibrationError(path, "cannot read the image (not a PNG OpenCV can decode)")
    if img.dtype not in (np.uint8, np.uint16):
        raise CalibrationError(path, f"expected an 8- or 16-bit image, got {img.dtype}")
    if img.ndim == 3:
        img = img[..., :3].mean(axis=2).astype(img.dtype)
    return img


def read_shots_folder(folder) -> ShotsFolder:
    """Read and check a whole shots folder (raises CalibrationError)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CalibrationError(folder, "not a folder")
    ph_path = folder / "phantom.json"
    if not ph_path.is_file():
        raise CalibrationError(folder, "no phantom.json (K, spheres_mm, sphere_diameter_mm)")
    h = hashlib.sha256(ph_path.read_bytes())
    phantom, K, fov = read_phantom(ph_path)
    pngs = sorted(p for p in folder.glob("*.png") if p.is_file())
    if not pngs:
        raise CalibrationError(folder, "no shots (NN.png with NN.json)")
    if len(pngs) > MAX_SHOTS:
        raise CalibrationError(folder, f"{len(pngs)} images, at most {MAX_SHOTS}")
    shots, shape = [], None
    for png in pngs:
        meta = png.with_suffix(".json")
        if not meta.is_file():
            raise CalibrationError(png, f"no {meta.name} beside it (T_S_Cali, T_S_C)")
        d = read_json(meta)
        T_S_Cali, T_S_C = _pose(d, "T_S_Cali", meta), _pose(d, "T_S_C", meta)
        img = read_image(png)
        if shape is not None and img.shape != shape:
            raise CalibrationError(png, f"image is {img.shape[1]}x{img.shape[0]}, the first was "
                                        f"{shape[1]}x{shape[0]}")
        if shape is None and not (0 <= K[0, 2] < img.shape[1] and 0 <= K[1, 2] < img.shape[0]):
            raise CalibrationError(ph_path, f"K's principal point ({K[0, 2]:g}, {K[1, 2]:g}) lies "
                                            f"outside the {img.shape[1]}x{img.shape[0]} images")
        shape = img.shape
        for p in (png, meta):
            h.update(p.name.encode())
            h.update(p.read_bytes())
        shots.append((png.stem, img, T_S_Cali, T_S_C))
    return ShotsFolder(phantom, K, fov, shots, h.hexdigest())
