"""The registration's input: :class:`XrayShot`, from a ``--shots DIR`` folder or a session's
``XRayImage``.

Folder (``register-xray --shots DIR``): ``NN.png`` + ``NN.json`` per shot. ``NN.png``: 8- or
16-bit grey, detector intensities in the detector frame (brighter = less attenuated), 0
outside the field of view. ``NN.json``: ``{"K": 3x3, "width": W, "height": H,
"T_P_source": 4x4}`` as a session's shots record them. Shots are returned in name order.
Every problem raises ``XRayImportError(file, reason)`` or ``GeometryError`` naming the file:
a PNG without its JSON or the reverse, an unreadable or colour image, a size that differs
from the JSON's, a non-rigid ``T_P_source``, a bad ``K``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from engine.geometry import GeometryError, RigidTransform, validate_intrinsics
from engine.registration_xray.similarity import KINDS
from engine.xray.source import XRayImportError, fov_mask

RIGID_TOL = 1e-4           # matrices written with ~6 decimals (as config files allow)


@dataclass(frozen=True, eq=False)
class XrayShot:
    """One X-ray for registration, in the detector frame (validated on construction:
    ``GeometryError`` / ``ValueError`` with the shot's name).

    ``image`` (H, W): ``kind`` "intensity" (detector intensities, brighter = less
    attenuated, 0 outside the field of view: the CLI's PNGs) or "attenuation"
    (``-ln(I/I0)``, bone bright: ``XRayImage.image``). ``mask``: True inside the field of
    view (None: the non-zero pixels for "intensity", every pixel otherwise). ``K``:
    intrinsics of this image; ``T_P_source``: the source on the patient marker (4x4 or
    RigidTransform).
    """

    name: str
    image: np.ndarray
    K: np.ndarray
    T_P_source: RigidTransform
    kind: str = "intensity"
    mask: Optional[np.ndarray] = None

    def __post_init__(self):
        what = f"shot {self.name}"
        if self.kind not in KINDS:
            raise ValueError(f"{what}: kind must be 'intensity' or 'attenuation', not {self.kind!r}")
        img = np.asarray(self.image)
        if img.ndim != 2 or min(img.shape) < 1:
            raise GeometryError(f"{what}: image must be a non-empty 2D array, got shape {img.shape}")
        if self.mask is not None and np.shape(self.mask) != img.shape:
            raise GeometryError(f"{what}: mask {np.shape(self.mask)} and image {img.shape} differ in size")
        K = validate_intrinsics(self.K, f"{what}: K")
        T = self.T_P_source
        if not isinstance(T, RigidTransform):
            T = RigidTransform.from_matrix(T, f"{what}: T_P_source", tol=RIGID_TOL)
        object.__setattr__(self, "image", img)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "T_P_source", T)

    @classmethod
    def from_xray_image(cls, name: str, xray, T_P_source) -> "XrayShot":
        """A shot from an ``engine.xray.XRayImage`` (attenuation, bone bright) and its
        frozen ``T_P_source``; the field of view from ``meta["fov_circle_px"]`` when the
        source recorded it, else every pixel."""
        circle = xray.meta.get("fov_circle_px")
        mask = fov_mask(xray.image.shape, tuple(circle)) if circle else None
        return cls(name, xray.image, xray.K, T_P_source, kind="attenuation", mask=mask)


def _read_png(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise XRayImportError(path, "not a readable PNG image")
    if img.ndim == 3:
        if img.shape[2] in (3, 4) and np.array_equal(img[..., 0], img[..., 1]) \
                and np.array_equal(img[..., 0], img[..., 2]):
            img = img[..., 0]
        else:
            raise XRayImportError(path, "a colour image; expected 8- or 16-bit grey detector intensities")
    if img.dtype not in (np.uint8, np.uint16):
        raise XRayImportError(path, f"{img.dtype} pixels; expected 8- or 16-bit grey")
    if not img.any():
        raise XRayImportError(path, "the image is blank (every pixel 0)")
    return img


def _read_meta(path: Path) -> dict:
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise XRayImportError(path, f"not valid JSON ({getattr(exc, 'msg', exc)})") from None
    if not isinstance(d, dict):
        raise XRayImportError(path, "expected a JSON object")
    missing = [k for k in ("K", "width", "height", "T_P_source") if k not in d]
    if missing:
        raise XRayImportError(path, f"missing {', '.join(missing)}")
    return d


def _size(v, what: str, path: Path) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise XRayImportError(path, f"{what} must be a positive integer, got {v!r}")
    return v


def read_shot(png: Path, meta_path: Path) -> XrayShot:
    """One shot from its two files (see the module docstring for the checks)."""
    d = _read_meta(meta_path)
    if d["T_P_source"] is None:
        raise XRayImportError(meta_path, "T_P_source is null: the shot has no tracked pose")
    try:
        K = validate_intrinsics(d["K"], "K")
        T = RigidTransform.from_matrix(d["T_P_source"], "T_P_source", tol=RIGID_TOL)
    except GeometryError as exc:
        raise GeometryError(f"{meta_path}: {exc}") from None
    w, h = _size(d["width"], "width", meta_path), _size(d["height"], "height", meta_path)
    img = _read_png(png)
    if img.shape != (h, w):
        raise XRayImportError(png, f"image is {img.shape[1]}x{img.shape[0]} pixels but "
                                   f"{meta_path.name} says {w}x{h}")
    return XrayShot(png.stem, img, K, T, kind="intensity")


def read_shot_folder(folder) -> list[XrayShot]:
    """Every ``NN.png`` / ``NN.json`` pair in ``folder``, in name order (at least one)."""
    f = Path(folder)
    if not f.is_dir():
        raise XRayImportError(f, "shots folder not found" if not f.exists() else "not a folder")
    pngs = {p.stem: p for p in f.iterdir() if p.suffix.lower() == ".png" and p.is_file()}
    metas = {p.stem: p for p in f.iterdir() if p.suffix.lower() == ".json" and p.is_file()}
    for stem in sorted(set(pngs) ^ set(metas)):
        have, lack = (pngs[stem], f"{stem}.json") if stem in pngs else (metas[stem], f"{stem}.png")
        raise XRayImportError(have, f"has no {lack} beside it")
    if not pngs:
        raise XRayImportError(f, "no shots (NN.png with NN.json) in the folder")
    return [read_shot(pngs[s], metas[s]) for s in sorted(pngs)]
