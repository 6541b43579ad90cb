"""The 3D view (VTK in Qt): CT bone surface in LPS mm, camera presets."""

from __future__ import annotations

import numpy as np
import vtkmodules.qt

vtkmodules.qt.PyQtImpl = "PySide6"
from vtkmodules.qt.QVTKRenderWindowInteractor import QVTKRenderWindowInteractor  # noqa: E402
from vtkmodules.vtkInteractionStyle import vtkInteractorStyleTrackballCamera  # noqa: E402
from vtkmodules.vtkRenderingCore import vtkActor, vtkPolyDataMapper, vtkRenderer  # noqa: E402
import vtkmodules.vtkRenderingOpenGL2  # noqa: E402,F401  (registers the OpenGL backend)
import vtkmodules.vtkRenderingFreeType  # noqa: E402,F401

from PySide6.QtCore import QTimer  # noqa: E402
from PySide6.QtWidgets import QVBoxLayout, QWidget  # noqa: E402
import time  # noqa: E402

# Camera presets in LPS: (direction from the focal point to the camera, view-up)
PRESETS = {
    "AP": (np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0])),         # from anterior
    "PA": (np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])),          # from posterior
    "Lateral": (np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])),     # from patient left
    "Surgeon": (np.array([-0.55, 0.75, 0.37]), np.array([0.0, 0.0, 1.0])),  # prone patient, surgeon at the side
}


class View3D(QWidget):
    """VTK render window with the bone surface; owns its renderer. GUI thread only."""

    def __init__(self, parent=None):
        super().__init__(parent)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        self.vtk_widget = QVTKRenderWindowInteractor(self)
        lay.addWidget(self.vtk_widget)
        self.renderer = vtkRenderer()
        self.renderer.SetBackground(0.07, 0.08, 0.09)
        self.render_window = self.vtk_widget.GetRenderWindow()
        self.render_window.AddRenderer(self.renderer)
        self.vtk_widget.SetInteractorStyle(vtkInteractorStyleTrackballCamera())
        self.bone_actor: vtkActor | None = None
        self._bone_wanted = True
        from console.panels.scene3d import Cannula

        self.cannula = Cannula()             # always in the scene; shown once tracked
        self._cannula_shown = False
        self.cannula.set_visible(False)
        for a in self.cannula.actors:
            self.renderer.AddActor(a)
        self._centre = np.zeros(3)
        self._radius = 300.0
        self._items: dict[str, list] = {}
        self._closed = False
        self.min_interval_s = 1 / 3.0
        self._last_render = 0.0
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.timeout.connect(self.render)
        self.renders = 0
        self.longest_render_ms = 0.0          # the longest frame so far (the GUI benchmark reads it)

    def start(self):
        self.vtk_widget.Initialize()
        self.vtk_widget.Start()
        self.warm_up()

    def warm_up(self):
        """Render each kind of item once, off screen of the user's attention, so their shaders
        compile now (llvmpipe takes ~100 ms a program) and not during the procedure."""
        from types import SimpleNamespace

        from console.panels.scene3d import frustum_lines, textured_detector

        c = np.array([[-10, -10, 100], [10, -10, 100], [10, 10, 100], [-10, 10, 100]], float)
        f = SimpleNamespace(source=np.zeros(3), corners=c, near=0.5 * c)     # a frustum's shape
        actors = [frustum_lines(f), textured_detector(f, np.zeros((8, 8), np.uint8))]
        for a in actors:
            self.renderer.AddActor(a)
        self.cannula.set_visible(True)
        self.render_window.Render()
        for a in actors:
            self.renderer.RemoveActor(a)
        self.cannula.set_visible(self._cannula_shown)
        self.render_window.Render()

    def set_bone_surface(self, poly):
        if self.bone_actor is not None:
            self.renderer.RemoveActor(self.bone_actor)
        mapper = vtkPolyDataMapper()
        mapper.SetInputData(poly)
        mapper.ScalarVisibilityOff()
        actor = vtkActor()
        actor.SetMapper(mapper)
        prop = actor.GetProperty()
        prop.SetColor(0.93, 0.88, 0.78)
        prop.SetSpecular(0.2)
        actor.SetVisibility(self._bone_wanted)
        self.renderer.AddActor(actor)
        self.bone_actor = actor
        b = poly.GetBounds()
        self._centre = np.array([(b[0] + b[1]) / 2, (b[2] + b[3]) / 2, (b[4] + b[5]) / 2])
        self._radius = 0.5 * float(np.linalg.norm([b[1] - b[0], b[3] - b[2], b[5] - b[4]]))
        self.set_preset("Surgeon")

    def set_bone_visible(self, visible: bool):
        """Hide the CT until it is registered to the patient (DESIGN.md: no CT in 3D before);
        remembered for a surface that arrives later."""
        self._bone_wanted = bool(visible)
        if self.bone_actor is not None and bool(self.bone_actor.GetVisibility()) != self._bone_wanted:
            self.bone_actor.SetVisibility(self._bone_wanted)
            self.request_render()

    # -- scene items (CT frame, LPS mm) ------------------------------------------------
    def _replace(self, key, actors):
        for a in self._items.pop(key, ()):
            self.renderer.RemoveActor(a)
        if actors:
            for a in actors:
                self.renderer.AddActor(a)
            self._items[key] = list(actors)

    def set_shot(self, key: str, frustum, image_u8):
        """Show (or replace) an accepted shot's frustum with its image on the detector plane."""
        from console.panels.scene3d import frustum_lines, textured_detector

        self._replace(f"shot:{key}", [frustum_lines(frustum, (0.3, 0.8, 1.0)), textured_detector(frustum, image_u8)])

    def clear_shot(self, key: str):
        self._replace(f"shot:{key}", None)

    def set_live_frustum(self, frustum):
        from console.panels.scene3d import frustum_lines

        self._replace("live", None if frustum is None else [frustum_lines(frustum, (1.0, 0.75, 0.2))])

    def set_cannula(self, tip_pre, axis_pre):
        """The tracked cannula at (tip, axis) in the CT frame; None hides it."""
        shown = tip_pre is not None
        if shown:
            self.cannula.move(tip_pre, axis_pre)
        if shown != self._cannula_shown:
            self._cannula_shown = shown
            self.cannula.set_visible(shown)

    def cannula_shown(self) -> bool:
        return self._cannula_shown

    def set_trajectory_colour(self, colour: str | None):
        """The cannula's trajectory in the live assessment's verdict colour (None: cyan)."""
        if colour != self.cannula.colour:
            self.cannula.set_colour(colour)
            if self._cannula_shown:
                self.request_render()

    def set_patient_marker(self, T_pre_P):
        from console.panels.scene3d import axes_actor

        self._replace("patient", None if T_pre_P is None else [axes_actor(T_pre_P)])

    def item_keys(self) -> list[str]:
        return sorted(self._items)

    def set_preset(self, name: str):
        direction, up = PRESETS[name]
        cam = self.renderer.GetActiveCamera()
        d = direction / np.linalg.norm(direction)
        cam.SetFocalPoint(*self._centre)
        cam.SetPosition(*(self._centre + d * self._radius * 3.2))
        cam.SetViewUp(*up)
        self.renderer.ResetCameraClippingRange()
        self.render()

    def set_max_rate(self, hz: float, multisamples: int | None = None):
        self.min_interval_s = 1.0 / hz
        if multisamples is not None:
            self.render_window.SetMultiSamples(int(multisamples))

    def request_render(self):
        """Render soon, at most ``1 / min_interval_s`` times a second (software OpenGL is slow)."""
        if self._timer.isActive():
            return
        wait = self.min_interval_s - (time.perf_counter() - self._last_render)
        self._timer.start(max(0, int(wait * 1000)))

    def render(self):
        if not self._closed:
            self._timer.stop()
            self._last_render = t0 = time.perf_counter()
            self.render_window.Render()
            self.renders += 1
            self.longest_render_ms = max(self.longest_render_ms, (time.perf_counter() - t0) * 1e3)

    def close_vtk(self):
        """Release the OpenGL context and the X connection VTK holds (call before the app exits)."""
        if self._closed:
            return
        self._closed = True
        self.vtk_widget.setUpdatesEnabled(False)      # no paint event may render after this
        self.vtk_widget.hide()
        self.renderer.RemoveAllViewProps()
        self.render_window.Finalize()
        self.vtk_widget.Finalize()
