"""Two orthogonal reformatted CT slices through a plan, and pixels on them back to CT points.

Both planes contain the plan's axis ``d`` (entry -> target). The *axial-oblique* plane is
spanned by ``d`` and ``h = unit(S × d)``, the horizontal direction across the axis (``S``
the CT's superior axis, +z): the axial plane tilted by the caudal angle, it shows the
lateral angle. The *sagittal-oblique* plane is spanned by ``d`` and ``v = d × h``: it shows
the caudal angle. Their normals (``v`` and ``h``) are orthogonal, so are the planes.
Each is laid out as a radiologist reads it: axial-oblique with the patient's left on the
image's right and posterior down (seen from the feet), sagittal-oblique with posterior on
the right and inferior down (seen from the patient's left; anterior on the left).

Pixel ``(u, v)`` (column, row; the centre of the top-left pixel at (0, 0)) of a slice is the
CT point ``pixel_to_lps @ (u, v, 0, 1)`` (LPS mm; the matrix's third column is the plane's
unit normal, so ``(u, v, w, 1)`` lies ``w`` mm off the plane). Pure numpy/scipy; any thread.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np
from scipy.ndimage import map_coordinates

from engine.orientation import direction_label

SLICE_NAMES = ("axial-oblique", "sagittal-oblique")
SLICE_TITLES = {"axial-oblique": "Axial oblique (along the plan, from the feet)",
                "sagittal-oblique": "Sagittal oblique (along the plan, from the patient's left)"}
# the layout: the CT direction each slice's +u and +v are brought closest to (LPS)
_PREFERRED = {"axial-oblique": ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),       # right = L, down = P
              "sagittal-oblique": ((0.0, 1.0, 0.0), (0.0, 0.0, -1.0))}   # right = P, down = I
BONE_WINDOW = (400.0, 1800.0)           # HU level, width: cortex and cancellous bone both readable
SCREW_MARKS_MM = (60.0, 90.0)           # the screw ends drawn from the entry along the axis


@dataclass(frozen=True, eq=False)
class PlanSlice:
    """One reformatted slice: ``image`` uint8 (H, W) in ``window`` (HU level, width);
    ``pixel_to_lps`` 4x4 (see the module doc); ``marks`` name -> (u, v) of the plan's
    ``entry``, ``target`` and the 60 / 90 mm screw ends; ``labels`` the patient direction
    of each edge ("right", "left", "top", "bottom")."""

    name: str
    title: str
    image: np.ndarray
    pixel_to_lps: np.ndarray
    pixel_mm: float
    marks: Mapping[str, tuple[float, float]]
    labels: Mapping[str, str]
    window: tuple[float, float] = BONE_WINDOW

    def point(self, u: float, v: float) -> np.ndarray:
        """The CT point (LPS mm) at pixel (u, v)."""
        return (self.pixel_to_lps @ np.array([float(u), float(v), 0.0, 1.0]))[:3]

    def pixel(self, p) -> tuple[float, float, float]:
        """(u, v, w): the pixel a CT point projects to and its distance ``w`` (mm) off the plane."""
        u, v, w, _ = np.linalg.solve(self.pixel_to_lps, np.append(np.asarray(p, float), 1.0))
        return float(u), float(v), float(w)


def _unit(a) -> np.ndarray:
    a = np.asarray(a, np.float64)
    return a / np.linalg.norm(a)


def slice_axes(entry, target) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """name -> (+u, +v, normal): unit LPS directions of each slice's columns, rows and normal."""
    d = _unit(np.subtract(target, entry))
    h = np.cross([0.0, 0.0, 1.0], d)
    if np.linalg.norm(h) < 1e-6:                    # a vertical axis: any horizontal will do
        h = np.array([1.0, 0.0, 0.0])
    h = _unit(h)
    v = np.cross(d, h)
    out = {}
    for name, normal in (("axial-oblique", v), ("sagittal-oblique", h)):
        right, down = (np.asarray(x) for x in _PREFERRED[name])
        col = right - (right @ normal) * normal
        if np.linalg.norm(col) < 0.2:               # the preferred right is nearly the normal
            col = np.cross(normal, down)
        col = _unit(col)
        row = np.cross(normal, col)
        if row @ down < 0:
            row = -row
        out[name] = (col, row, np.cross(col, row))
    return out


def default_pixel_mm(volume) -> float:
    """The CT's finest spacing, kept within [0.5, 1] mm (sharp enough to click a point)."""
    return float(np.clip(np.min(volume.spacing), 0.5, 1.0))


def reformat(volume, entry, target, *, pixel_mm: float | None = None, field_mm: float | None = None,
             window: tuple[float, float] = BONE_WINDOW) -> tuple[PlanSlice, PlanSlice]:
    """The axial- and sagittal-oblique slices through the plan ``entry`` -> ``target`` (LPS
    mm), centred on its midpoint, ``field_mm`` square (default: the plan's length + 60 mm,
    at least 160 and at most 400) at ``pixel_mm`` (default :func:`default_pixel_mm`);
    trilinear HU, air (-1000) outside the CT. Takes a few ms for 300² pixels."""
    e, g = np.asarray(entry, np.float64), np.asarray(target, np.float64)
    length = float(np.linalg.norm(g - e))
    if length < 1e-6:
        raise ValueError("entry and target coincide: no plane through the plan")
    px = float(pixel_mm or default_pixel_mm(volume))
    field = float(field_mm or np.clip(length + 60.0, 160.0, 400.0))
    n = int(round(field / px)) + 1 | 1              # odd: the plan's midpoint is a pixel centre
    centre = (e + g) / 2
    inv = np.linalg.inv(volume.affine)
    grid = np.arange(n, dtype=np.float64)
    d = (g - e) / length
    out = []
    for name, (col, row, normal) in slice_axes(e, g).items():
        origin = centre - (n - 1) / 2 * px * (col + row)
        A = np.eye(4)
        A[:3, 0], A[:3, 1], A[:3, 2], A[:3, 3] = px * col, px * row, normal, origin
        pts = origin + px * (grid[None, :, None] * col + grid[:, None, None] * row)   # [v, u, 3]
        ijk = pts.reshape(-1, 3) @ inv[:3, :3].T + inv[:3, 3]
        hu = map_coordinates(volume.hu, ijk.T, order=1, mode="constant", cval=-1000.0,
                             output=np.float32).reshape(n, n)
        level, width = window
        img = np.clip((hu - (level - width / 2)) / width * 255.0 + 0.5, 0, 255).astype(np.uint8)
        img.setflags(write=False)
        A.setflags(write=False)

        def uv(p):
            r = np.asarray(p) - origin
            return (float(r @ col / px), float(r @ row / px))
        marks = {"entry": uv(e), "target": uv(g), **{f"{L:g}": uv(e + L * d) for L in SCREW_MARKS_MM}}
        labels = {"right": direction_label(col), "left": direction_label(-col),
                  "top": direction_label(-row), "bottom": direction_label(row)}
        out.append(PlanSlice(name, SLICE_TITLES[name], img, A, px, marks, labels, tuple(window)))
    return out[0], out[1]
