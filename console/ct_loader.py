"""Loads the configured CT off the GUI thread, then extracts its bone surface.

The stack can start (and the first DRR preview come) as soon as the CT is read: the bone
surface for the 3D view follows. Progress is reported all the way (a CT of 500 slices
takes seconds to read, its surface seconds more).
"""

from __future__ import annotations

from PySide6.QtCore import QThread, Signal

from engine.config import Config
from engine.ct.volume import CTLoadError


class CTLoader(QThread):
    """Worker thread: ``progress(fraction, text)``, ``ct_ready(LoadedCT)`` once the CT is
    read (and its content hash taken, which the session records), then
    ``surface_ready(vtkPolyData)``; or ``failed(message)``. Signals arrive queued on the
    GUI thread."""

    progress = Signal(float, str)
    ct_ready = Signal(object)
    surface_ready = Signal(object)
    failed = Signal(str)

    FIRST_PREVIEW_WAIT_S = 3.0

    def __init__(self, cfg: Config, parent=None, ct=None):
        import threading

        super().__init__(parent)
        self.setObjectName("ct-loader")
        self._cfg = cfg
        self._ct = ct
        self.go_on = threading.Event()       # set when the first preview shows (or to hurry)

    def run(self):
        from engine.ct.source import load_configured_ct

        from console.vtk_util import bone_surface

        try:
            self.progress.emit(0.05, "Loading CT ...")
            ct = self._ct or load_configured_ct(self._cfg)
            self.progress.emit(0.35, "Checking the CT ...")
            ct.volume.content_hash()                      # once, here, off the GUI thread
            self.ct_ready.emit(ct)
            # the two cores go to the first DRR preview first; the 3D surface can wait a moment
            self.go_on.wait(self.FIRST_PREVIEW_WAIT_S)
            self.progress.emit(0.5, "Extracting bone surface ...")
            poly = bone_surface(ct.volume.hu, ct.volume.affine, self._cfg.drr.bone_threshold_hu,
                                target_triangles=self._cfg.ui.bone_mesh_triangles,
                                progress=lambda f: self.progress.emit(0.5 + 0.5 * f, "Extracting bone surface ..."))
            self.surface_ready.emit(poly)
        except CTLoadError as exc:
            self.failed.emit(f"CT not loaded: {exc}")
        except (OSError, ValueError, MemoryError) as exc:
            self.failed.emit(f"CT not loaded: {type(exc).__name__}: {exc}")
