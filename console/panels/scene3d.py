"""VTK actors for the 3D view, all in the CT frame (LPS mm): X-ray frusta with their image
textured on the detector plane, the cannula with its extended trajectory, marker axes.
Every point comes from the engine (``engine.presentation.Frustum``, the tool event): this
module only builds VTK objects from them.

Texture trap: VTK image rows start at the bottom, numpy rows at the top; the image is
flipped once here and the texture coordinates say which corner is pixel (−0.5, −0.5).
"""

from __future__ import annotations

import numpy as np
from vtkmodules.util.numpy_support import numpy_to_vtk
from vtkmodules.vtkCommonCore import vtkPoints
from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkImageData, vtkPolyData
from vtkmodules.vtkFiltersSources import vtkLineSource, vtkSphereSource
from vtkmodules.vtkFiltersCore import vtkTubeFilter
from vtkmodules.vtkRenderingCore import vtkActor, vtkPolyDataMapper, vtkTexture



def _lines_polydata(points: np.ndarray, segments) -> vtkPolyData:
    pts = vtkPoints()
    for p in points:
        pts.InsertNextPoint(*map(float, p))
    cells = vtkCellArray()
    for a, b in segments:
        cells.InsertNextCell(2)
        cells.InsertCellPoint(a)
        cells.InsertCellPoint(b)
    poly = vtkPolyData()
    poly.SetPoints(pts)
    poly.SetLines(cells)
    return poly


def _actor(poly, color, width=2.0, opacity=1.0) -> vtkActor:
    m = vtkPolyDataMapper()
    m.SetInputData(poly)
    a = vtkActor()
    a.SetMapper(m)
    p = a.GetProperty()
    p.SetColor(*color)
    p.SetLineWidth(width)
    p.SetOpacity(opacity)
    return a


def frustum_lines(frustum, color=(0.3, 0.8, 1.0)) -> vtkActor:
    """The cone from near the patient to the detector (not from the source across the
    scene): edges between the two rectangles, and around both."""
    pts = np.vstack([frustum.near, frustum.corners])
    seg = [(0, 4), (1, 5), (2, 6), (3, 7), (0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4)]
    return _actor(_lines_polydata(pts, seg), color, 2.0)


TEXTURE_PX = 256        # the 3D view is small: a 768² texture would only cost upload time


def textured_detector(frustum, image_u8: np.ndarray) -> vtkActor:
    """A quad on the detector plane carrying the (H, W) uint8 detector-frame image, pixel
    (0, 0) at the top-left corner as seen from the source (at most ``TEXTURE_PX`` wide)."""
    step = max(1, int(np.ceil(max(image_u8.shape[:2]) / TEXTURE_PX)))
    image_u8 = np.ascontiguousarray(image_u8[::step, ::step])
    h, w = image_u8.shape[:2]
    pts = vtkPoints()
    for p in frustum.corners:
        pts.InsertNextPoint(*map(float, p))
    quad = vtkCellArray()
    quad.InsertNextCell(4)
    for i in range(4):
        quad.InsertCellPoint(i)
    poly = vtkPolyData()
    poly.SetPoints(pts)
    poly.SetPolys(quad)
    # texture (s, t): t = 0 is the VTK image's first row = the numpy image's last row
    tc = numpy_to_vtk(np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float32), deep=True)
    tc.SetName("tcoords")
    poly.GetPointData().SetTCoords(tc)
    img = vtkImageData()
    img.SetDimensions(w, h, 1)
    flat = np.ascontiguousarray(np.asarray(image_u8, np.uint8)[::-1]).ravel()
    arr = numpy_to_vtk(flat, deep=True)
    arr.SetNumberOfComponents(1)
    img.GetPointData().SetScalars(arr)
    tex = vtkTexture()
    tex.SetInputData(img)
    tex.InterpolateOn()
    # opaque: any translucent actor sends every frame through VTK's order-independent
    # translucency pass (extra framebuffers, a blit), costly in software OpenGL
    a = _actor(poly, (1, 1, 1), 1.0, 1.0)
    a.SetTexture(tex)
    a.GetProperty().LightingOff()
    # The corners run clockwise as seen from the source (VTK's back face): the image is drawn
    # from the source's side only. From behind it would be mirrored, and on the side where
    # the teardrop's detector stands it would hide the bone from the 3D view's camera.
    a.GetProperty().FrontfaceCullingOn()
    return a


TRAJECTORY_RGB = {None: (0.0, 0.9, 1.0), "green": (0.0, 0.62, 0.45), "amber": (0.9, 0.62, 0.0),
                  "red": (0.84, 0.37, 0.0)}


class Cannula:
    """The tracked cannula: body tube behind the tip, trajectory line ahead of it in the
    verdict's colour, tip sphere. Built once; :meth:`move` and :meth:`set_colour` change the
    sources and the line's colour in place (a move or a verdict flip costs no new actors,
    mappers or shaders on the GUI thread, only the next frame)."""

    def __init__(self, body_mm: float = 150.0, ahead_mm: float = 120.0):
        self.body_mm, self.ahead_mm = float(body_mm), float(ahead_mm)
        self._body = vtkLineSource()
        tube = vtkTubeFilter()
        tube.SetInputConnection(self._body.GetOutputPort())
        tube.SetRadius(2.5)
        tube.SetNumberOfSides(16)
        self._ahead = vtkLineSource()
        self._sphere = vtkSphereSource()
        self._sphere.SetRadius(3.0)
        self.body = _actor_on(tube, (0.75, 0.75, 0.8))
        self.line = _actor_on(self._ahead, TRAJECTORY_RGB[None], 4.0)
        self.tip = _actor_on(self._sphere, (1.0, 0.86, 0.0))
        self.actors = (self.body, self.line, self.tip)
        self.colour: str | None = None
        self.move(np.zeros(3), np.array([0.0, 0.0, 1.0]))

    def move(self, tip_pre, axis_pre) -> None:
        tip = np.asarray(tip_pre, float)
        ax = np.asarray(axis_pre, float)
        self._body.SetPoint1(*(tip - self.body_mm * ax))
        self._body.SetPoint2(*tip)
        self._ahead.SetPoint1(*tip)
        self._ahead.SetPoint2(*(tip + self.ahead_mm * ax))
        self._sphere.SetCenter(*tip)

    def set_colour(self, colour: str | None) -> None:
        self.colour = colour
        self.line.GetProperty().SetColor(*TRAJECTORY_RGB.get(colour, TRAJECTORY_RGB[None]))

    def set_visible(self, visible: bool) -> None:
        for a in self.actors:
            a.SetVisibility(bool(visible))


def _actor_on(source, color, width=2.0) -> vtkActor:
    """An actor fed by a pipeline (it re-executes when its source changes)."""
    m = vtkPolyDataMapper()
    m.SetInputConnection(source.GetOutputPort())
    a = vtkActor()
    a.SetMapper(m)
    a.GetProperty().SetColor(*color)
    a.GetProperty().SetLineWidth(width)
    return a


def axes_actor(T, length=40.0) -> vtkActor:
    """RGB lines for a frame's x, y, z axes (a tracked marker); ``T`` a 4x4 in the CT frame."""
    T = np.asarray(T, float)
    o, R = T[:3, 3], T[:3, :3]
    pts = np.vstack([o, o + length * R[:, 0], o, o + length * R[:, 1], o, o + length * R[:, 2]])
    poly = _lines_polydata(pts, [(0, 1), (2, 3), (4, 5)])
    cols = numpy_to_vtk(np.array([[255, 60, 60], [60, 255, 60], [80, 140, 255]], np.uint8), deep=True)
    cols.SetName("colors")
    poly.GetCellData().SetScalars(cols)
    a = _actor(poly, (1, 1, 1), 4.0)
    return a
