"""The 3D view: CT bone surface in LPS mm, the accepted shots' frusta, the cannula, presets.

The scene is drawn off the GUI thread (``console.panels.scene_thread``): this widget only
paints the latest frame it was sent, and turns the mouse into camera moves (left drag
rotates about the focal point, right drag or the wheel zooms, middle or Shift + left drag
pans). Every method posts its change to the scene thread and returns at once; ``pixels()``
and ``call()`` wait for it. GUI thread only.
"""

from __future__ import annotations

import math

import numpy as np
from PySide6.QtCore import QRectF, Qt, Signal
from PySide6.QtGui import QColor, QImage, QPainter
from PySide6.QtWidgets import QSizePolicy, QWidget

from console.panels.scene_thread import SceneThread

# Camera presets in LPS: (direction from the focal point to the camera, view-up)
PRESETS = {
    "AP": (np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0])),         # from anterior
    "PA": (np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])),          # from posterior
    "Lateral": (np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])),     # from patient left
    "Surgeon": (np.array([-0.55, 0.75, 0.37]), np.array([0.0, 0.0, 1.0])),  # prone patient, surgeon at the side
}
INTERACTIVE_HZ = 15.0       # frames while the operator drags the camera
ROTATE_DEG_PER_PX = 0.4


class View3D(QWidget):
    """The 3D panel. ``renders`` / ``longest_render_ms``: the scene thread's frames."""

    frame_ready = Signal(object)           # emitted on the scene thread; received on the GUI thread
    scene_error = Signal(str)              # likewise: a frame failed, or the scene thread ended

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        self.setMinimumSize(80, 60)
        self.setAttribute(Qt.WidgetAttribute.WA_OpaquePaintEvent)
        self._frame: QImage | None = None
        self._frame_array: np.ndarray | None = None
        self.frames_shown = 0
        self.frame_ready.connect(self._show_frame, Qt.ConnectionType.QueuedConnection)
        self.scene_error.connect(self._show_error, Qt.ConnectionType.QueuedConnection)
        self.error_text: str | None = None     # said over the last frame while it is not current
        from engine import thread_priority

        from console.panels.scene3d import Cannula

        self.cannula = Cannula()                # handed to the scene thread, which alone uses it
        self.cannula.set_visible(False)
        self.scene = SceneThread(self.frame_ready.emit, background=thread_priority.background, setup=self._build,
                                 on_error=self.scene_error.emit)
        self.bone_actor = None                 # the scene thread's; read it only through call()
        self._bone_poly = None
        self._bone_wanted = True
        self._cannula_shown = False
        self._traj_colour: str | None = None
        self._keys: set[str] = set()
        self._centre = np.zeros(3)
        self._radius = 300.0
        self._closed = False
        self._started = False
        self._min_interval = self.scene.min_interval_s     # at rest; set_max_rate changes it
        self._drag: tuple | None = None
        self._items: dict[str, list] = {}      # the scene thread's actors by key

    # -- life ---------------------------------------------------------------------------
    def start(self) -> bool:
        """Start the scene thread (its window, the cannula, the shaders compiled once);
        False, and a message in the panel, when no offscreen OpenGL window can be made."""
        if self._started:
            return self.scene.error is None
        self._started = True
        if not self.scene.start():
            self.update()
            return False
        self.scene.min_interval_s = self._min_interval
        self.scene.resize(*self._pixel_size())
        self.scene.post(self._warm_up, render=True)
        return True

    def _build(self):
        """On the scene thread, first: the cannula's actors into the scene."""
        for a in self.cannula.actors:
            self.scene.renderer.AddActor(a)

    def _warm_up(self):
        """Render each kind of item once so their shaders compile now (llvmpipe takes ~100 ms
        a program), on the scene thread, and not when the first shot arrives."""
        from types import SimpleNamespace

        from console.panels.scene3d import frustum_lines, textured_detector

        c = np.array([[-10, -10, 100], [10, -10, 100], [10, 10, 100], [-10, 10, 100]], float)
        f = SimpleNamespace(source=np.zeros(3), corners=c, near=0.5 * c)     # a frustum's shape
        actors = [frustum_lines(f), textured_detector(f, np.zeros((8, 8), np.uint8))]
        ren, rw = self.scene.renderer, self.scene.render_window
        for a in actors:
            ren.AddActor(a)
        self.cannula.set_visible(True)
        rw.Render()
        for a in actors:
            ren.RemoveActor(a)
        self.cannula.set_visible(self._cannula_shown)

    def close_vtk(self):
        """Stop the scene thread and release its OpenGL context (call before the app exits)."""
        if self._closed:
            return
        self._closed = True
        self.scene.stop()

    @property
    def renders(self) -> int:
        return self.scene.renders

    @property
    def longest_render_ms(self) -> float:
        return self.scene.longest_render_ms

    @longest_render_ms.setter
    def longest_render_ms(self, v: float) -> None:
        self.scene.longest_render_ms = float(v)

    @property
    def min_interval_s(self) -> float:
        return self.scene.min_interval_s

    # -- painting (GUI thread) ---------------------------------------------------------
    def _pixel_size(self) -> tuple[int, int]:
        r = self.devicePixelRatioF()
        return max(1, int(self.width() * r)), max(1, int(self.height() * r))

    def resizeEvent(self, ev):
        super().resizeEvent(ev)
        if self._started and not self._closed:
            self.scene.resize(*self._pixel_size())

    def _show_error(self, message: str) -> None:
        if not self._closed:
            self.error_text = message
            self.update()

    def _stale(self) -> str | None:
        """Why the frame shown is not the scene now (None: it is, or nothing is shown)."""
        if self._closed or not self._started:
            return None
        if self.scene.error or not self.scene.alive():
            return self.scene.error or "the 3D scene thread stopped"
        if self.scene.failures > 0:
            return self.error_text or "a frame failed"
        return None

    def _show_frame(self, frame: np.ndarray) -> None:
        if self._closed:
            return
        self.error_text = None
        h, w, _ = frame.shape
        self._frame_array = frame
        self._frame = QImage(frame.data, w, h, 3 * w, QImage.Format.Format_RGB888)
        self.frames_shown += 1
        self.update()

    def paintEvent(self, ev):
        p = QPainter(self)
        if self._frame is None:
            p.fillRect(self.rect(), QColor(18, 20, 23))
            if self.scene.error:
                p.setPen(QColor(230, 159, 0))
                p.drawText(self.rect(), Qt.AlignmentFlag.AlignCenter | Qt.TextFlag.TextWordWrap,
                           f"3D view unavailable: {self.scene.error}")
        else:
            p.drawImage(QRectF(self.rect()), self._frame)
            why = self._stale()
            if why:                            # a frozen picture must not pass for a live one
                band = self.rect().adjusted(0, 0, 0, -(self.height() - min(self.height(), 64)))
                p.fillRect(band, QColor(213, 94, 0))
                p.setPen(QColor(255, 255, 255))
                p.drawText(band.adjusted(8, 0, -8, 0), Qt.AlignmentFlag.AlignCenter | Qt.TextFlag.TextWordWrap,
                           f"3D VIEW STOPPED — NOT CURRENT: {why}")
        p.end()

    def pixels(self, timeout: float = 10.0) -> np.ndarray:
        """The scene rendered now at the widget's size, (H, W, 3) uint8, top row first."""
        return self.scene.render_now(timeout).copy()      # the panel's QImage keeps the original

    def call(self, fn, timeout: float = 10.0):
        """``fn(renderer)`` on the scene thread; its result."""
        return self.scene.call(lambda: fn(self.scene.renderer), timeout)

    # -- the camera by hand ---------------------------------------------------------------
    def mousePressEvent(self, ev):
        b = ev.button()
        shift = bool(ev.modifiers() & Qt.KeyboardModifier.ShiftModifier)
        mode = ("pan" if b == Qt.MouseButton.MiddleButton or (b == Qt.MouseButton.LeftButton and shift) else
                "rotate" if b == Qt.MouseButton.LeftButton else "zoom" if b == Qt.MouseButton.RightButton else None)
        self._drag = None if mode is None else (mode, ev.position())
        if mode is not None:
            self.scene.min_interval_s = 1.0 / INTERACTIVE_HZ

    def mouseMoveEvent(self, ev):
        if self._drag is None:
            return
        mode, last = self._drag
        pos = ev.position()
        dx, dy = pos.x() - last.x(), pos.y() - last.y()
        self._drag = (mode, pos)
        if mode == "rotate":
            self._camera(lambda cam, ren: (cam.Azimuth(-dx * ROTATE_DEG_PER_PX), cam.Elevation(dy * ROTATE_DEG_PER_PX),
                                           cam.OrthogonalizeViewUp()))
        elif mode == "zoom":
            self._camera(lambda cam, ren: cam.Dolly(1.01 ** (-dy)))
        else:
            h = max(1, self.height())
            self._camera(lambda cam, ren: _pan(cam, dx / h, dy / h))

    def mouseReleaseEvent(self, ev):
        self._end_drag()

    def _end_drag(self):
        self._drag = None
        self.scene.min_interval_s = self._min_interval

    def hideEvent(self, ev):
        """Hidden (another image full screen): no frames, and a drag whose release never came ends."""
        super().hideEvent(ev)
        self._end_drag()
        self.scene.set_paused(True)

    def showEvent(self, ev):
        super().showEvent(ev)
        self.scene.set_paused(False)
        if self._started and not self._closed:
            self.scene.request()

    def wheelEvent(self, ev):
        steps = ev.angleDelta().y() / 120.0
        self._camera(lambda cam, ren: cam.Dolly(1.1 ** steps))

    def _camera(self, fn) -> None:
        def task():
            ren = self.scene.renderer
            fn(ren.GetActiveCamera(), ren)
            ren.ResetCameraClippingRange()
        self.scene.post(task, render=True)

    # -- the scene (posted to the scene thread) --------------------------------------------
    def set_bone_surface(self, poly):
        b = poly.GetBounds()
        self._centre = np.array([(b[0] + b[1]) / 2, (b[2] + b[3]) / 2, (b[4] + b[5]) / 2])
        self._radius = 0.5 * float(np.linalg.norm([b[1] - b[0], b[3] - b[2], b[5] - b[4]]))
        wanted = self._bone_wanted

        def task():
            from vtkmodules.vtkRenderingCore import vtkActor, vtkPolyDataMapper

            ren = self.scene.renderer
            if self.bone_actor is not None:
                ren.RemoveActor(self.bone_actor)
            mapper = vtkPolyDataMapper()
            mapper.SetInputData(poly)
            mapper.ScalarVisibilityOff()
            actor = vtkActor()
            actor.SetMapper(mapper)
            prop = actor.GetProperty()
            prop.SetColor(0.93, 0.88, 0.78)
            prop.SetSpecular(0.2)
            actor.SetVisibility(wanted and self._bone_wanted)
            ren.AddActor(actor)
            self.bone_actor = actor
            self._bone_poly = poly             # held here: its last reference goes on this thread

        self.scene.post(task)
        self.set_preset("Surgeon")

    def set_bone_visible(self, visible: bool):
        """Hide the CT until it is registered to the patient (DESIGN.md: no CT in 3D before);
        remembered for a surface that arrives later."""
        if bool(visible) == self._bone_wanted:
            return
        self._bone_wanted = bool(visible)

        def task():
            if self.bone_actor is not None:
                self.bone_actor.SetVisibility(self._bone_wanted)

        self.scene.post(task, render=True)

    def bone_visible(self) -> bool:
        """Whether the bone is drawn (False before a surface exists)."""
        return bool(self.call(lambda ren: self.bone_actor is not None and self.bone_actor.GetVisibility()))

    def _replace(self, key, make):
        """Swap the actors under ``key`` for ``make()`` (built on the scene thread; None: none)."""
        if make is None:
            self._keys.discard(key)
        else:
            self._keys.add(key)

        def task():
            ren = self.scene.renderer
            for a in self._items.pop(key, ()):
                ren.RemoveActor(a)
            actors = make() if make is not None else None
            if actors:
                for a in actors:
                    ren.AddActor(a)
                self._items[key] = list(actors)

        self.scene.post(task, render=True)

    def set_shot(self, key: str, frustum, image_u8):
        """Show (or replace) an accepted shot's frustum with its image on the detector plane."""
        from console.panels.scene3d import frustum_lines, textured_detector

        img = np.array(image_u8, np.uint8, copy=True)      # the scene thread reads it later
        self._replace(f"shot:{key}", lambda: [frustum_lines(frustum, (0.3, 0.8, 1.0)), textured_detector(frustum, img)])

    def clear_shot(self, key: str):
        self._replace(f"shot:{key}", None)

    def set_live_frustum(self, frustum):
        from console.panels.scene3d import frustum_lines

        self._replace("live", None if frustum is None else lambda: [frustum_lines(frustum, (1.0, 0.75, 0.2))])

    def set_cannula(self, tip_pre, axis_pre):
        """The tracked cannula at (tip, axis) in the CT frame; None hides it."""
        shown = tip_pre is not None
        changed = shown != self._cannula_shown
        self._cannula_shown = shown
        tip = None if tip_pre is None else np.array(tip_pre, float)
        axis = None if axis_pre is None else np.array(axis_pre, float)

        def task():
            if tip is not None:
                self.cannula.move(tip, axis)
            if changed:
                self.cannula.set_visible(shown)

        self.scene.post(task, render=True)

    def cannula_shown(self) -> bool:
        return self._cannula_shown

    def set_trajectory_colour(self, colour: str | None):
        """The cannula's trajectory in the live assessment's verdict colour (None: cyan)."""
        if colour == self._traj_colour:
            return
        self._traj_colour = colour
        self.scene.post(lambda: self.cannula.set_colour(colour), render=self._cannula_shown)

    def set_patient_marker(self, T_pre_P):
        from console.panels.scene3d import axes_actor

        T = None if T_pre_P is None else np.array(T_pre_P, float)
        self._replace("patient", None if T is None else lambda: [axes_actor(T)])

    def item_keys(self) -> list[str]:
        return sorted(self._keys)

    def set_preset(self, name: str):
        direction, up = PRESETS[name]
        d = direction / np.linalg.norm(direction)
        centre, radius = self._centre.copy(), self._radius

        def set_camera(cam, ren):
            cam.SetFocalPoint(*centre)
            cam.SetPosition(*(centre + d * radius * 3.2))
            cam.SetViewUp(*up)

        self._camera(set_camera)
        self.render()

    def set_max_rate(self, hz: float, multisamples: int | None = None):
        self._min_interval = 1.0 / hz
        self.scene.min_interval_s = self._min_interval
        if multisamples is not None:
            self.scene.post(lambda: self.scene.render_window.SetMultiSamples(int(multisamples)))

    def request_render(self):
        """A frame soon, at most ``1 / min_interval_s`` a second (software OpenGL is slow)."""
        if not self._closed:
            self.scene.request()

    def render(self):
        """A frame as soon as the scene thread is free (not rate-limited)."""
        if not self._closed and self._started:
            self.scene.post(self.scene._render)


def _pan(cam, fx: float, fy: float) -> None:
    """Move the camera and its focal point across the view by fractions of the view height."""
    fp, pos = np.array(cam.GetFocalPoint()), np.array(cam.GetPosition())
    dist = float(np.linalg.norm(pos - fp))
    height = 2 * dist * math.tan(math.radians(cam.GetViewAngle() / 2))
    up = np.array(cam.GetViewUp())
    fwd = (fp - pos) / max(dist, 1e-9)
    right = np.cross(fwd, up)
    shift = (-fx * right + fy * up) * height
    cam.SetFocalPoint(*(fp + shift))
    cam.SetPosition(*(pos + shift))

