"""The 3D view's renderer on its own thread: a VTK scene in an offscreen window.

Software OpenGL (llvmpipe) takes 10-35 ms for one frame of the bone, three frusta and the
cannula on two shared cores; drawn on the GUI thread that was the console's longest block
while aligning (issue 11). Here every VTK object lives on one thread, the scene thread:
callers post functions that change the scene (:meth:`SceneThread.post`) or ask for a value
(:meth:`SceneThread.call`, which waits), and ask for a frame (:meth:`request`); frames come at
most ``1 / min_interval_s`` a second and each one goes to ``on_frame`` as an (H, W, 3) uint8
array, top row first. VTK releases the GIL while it renders and while
``vtkWindowToImageFilter`` reads the pixels back (``GetRGBACharPixelData`` would not: measured,
it held the GIL ~50 ms a frame), so the GUI thread runs on meanwhile. The window is offscreen
with no X: EGL (Mesa's llvmpipe here, the GPU's driver on a workstation with one), else
OSMesa, else VTK's default window, offscreen. No Qt here.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

import numpy as np

log = logging.getLogger(__name__)


def offscreen_window():
    """An offscreen VTK render window that needs no X display, and its class name; raises
    RuntimeError when none can be made. Each kind is initialised and checked before its first
    frame: rendering into a window whose context failed crashes VTK (a segfault, not an
    exception), e.g. EGL with no vendor library and no OSMesa."""
    import vtkmodules.vtkRenderingOpenGL2 as gl
    from vtkmodules.vtkRenderingCore import vtkRenderWindow

    tried = []
    kinds = [(name, getattr(gl, name, None)) for name in ("vtkEGLRenderWindow", "vtkOSOpenGLRenderWindow")]
    kinds.append(("default", vtkRenderWindow))
    for name, cls in kinds:
        if cls is None:
            continue
        try:
            rw = cls()
            rw.SetOffScreenRendering(1)
            rw.SetSize(8, 8)
            rw.Initialize()
            if rw.GetInitialized() and rw.SupportsOpenGL():
                rw.Render()
                return rw, rw.GetClassName()
            tried.append(f"{name}: no OpenGL context")
        except Exception as exc:               # noqa: BLE001 - any failure: try the next kind
            tried.append(f"{name}: {exc}")
        log.info("3D view: %s", tried[-1])
    raise RuntimeError("no offscreen OpenGL window (" + "; ".join(tried) + ")")


class SceneThread:
    """Owns ``renderer`` and ``render_window``; only its thread touches them (or any actor)."""

    def __init__(self, on_frame, background=None, setup=None, name: str = "scene-3d", on_error=None):
        """``background()``: lowers the thread's priority; ``setup()``: runs on the thread
        once its window exists, before anything posted; ``on_error(message)``: a frame failed
        or the thread ended for good (called on the scene thread)."""
        self._on_frame = on_frame
        self._on_error = on_error
        self._paused = False
        self._running = False                  # between a window made and the loop's end
        self.failures = 0                      # frames failed in a row (0: the last one came)
        self._background = background
        self._setup = setup
        self._tasks: deque = deque()
        self._cv = threading.Condition()
        self._want = False
        self._stopping = False
        self._size = (320, 240)
        self._sized = None
        self.min_interval_s = 1 / 3.0
        self._last = 0.0
        self.renders = 0
        self.longest_render_ms = 0.0
        self.window_class = ""
        self.error: str | None = None
        self.renderer = self.render_window = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    # -- any thread ---------------------------------------------------------------------
    def start(self, timeout: float = 30.0) -> bool:
        """Start the thread and wait until its window exists; False (and ``error``) if it failed."""
        self._thread.start()
        if not self._ready.wait(timeout):
            self.error = f"no OpenGL window after {timeout:g} s"
            self._fail(self.error)
        return self.error is None and self.render_window is not None

    def set_paused(self, paused: bool) -> None:
        """Paused: no frames for requests (the panel is hidden); they come on resume."""
        with self._cv:
            self._paused = bool(paused)
            self._cv.notify()

    def _fail(self, message: str) -> None:
        if self._on_error is not None:
            try:
                self._on_error(message)
            except Exception:                  # noqa: BLE001 - telling must not end the thread
                log.exception("3D view: reporting an error")

    def post(self, fn, render: bool = False) -> None:
        """Run ``fn()`` on the scene thread, in order; ``render``: a frame after it."""
        with self._cv:
            self._tasks.append(fn)
            self._want = self._want or render
            self._cv.notify()

    def call(self, fn, timeout: float = 10.0):
        """Run ``fn()`` on the scene thread and return its result (re-raising its exception)."""
        if threading.current_thread() is self._thread:
            return fn()
        if not self._running:
            raise RuntimeError(f"the 3D scene thread is not running ({self.error or 'not started'})")
        box, done = {}, threading.Event()

        def task():
            try:
                box["v"] = fn()
            except BaseException as exc:       # noqa: BLE001 - handed back to the caller
                box["e"] = exc
            done.set()

        self.post(task)
        deadline = time.perf_counter() + timeout
        while not done.wait(0.05):
            if not self._running:
                raise RuntimeError(f"the 3D scene thread is not running ({self.error or 'closed'})")
            if time.perf_counter() > deadline:
                raise TimeoutError("the 3D scene thread did not answer")
        if "e" in box:
            raise box["e"]
        return box.get("v")

    def request(self) -> None:
        """A frame soon (at most one per ``min_interval_s``; requests in between coalesce)."""
        with self._cv:
            self._want = True
            self._cv.notify()

    def resize(self, w: int, h: int) -> None:
        with self._cv:
            self._size = (max(1, int(w)), max(1, int(h)))
            self._want = True
            self._cv.notify()

    def render_now(self, timeout: float = 10.0) -> np.ndarray:
        """A frame rendered now, whatever the rate limit (tests, screenshots); also sent on."""
        return self.call(self._render, timeout)

    def stop(self, timeout: float = 5.0) -> None:
        with self._cv:
            self._stopping = True
            self._cv.notify()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    def alive(self) -> bool:
        """Running: its window made and its loop not ended."""
        return self._running and self._thread.is_alive()

    # -- the scene thread ---------------------------------------------------------------
    def _run(self) -> None:
        from vtkmodules.vtkRenderingCore import vtkRenderer, vtkWindowToImageFilter
        import vtkmodules.vtkRenderingFreeType  # noqa: F401

        if self._background is not None:
            self._background()                 # before the context: llvmpipe's threads inherit it
        try:
            rw, self.window_class = offscreen_window()
            ren = vtkRenderer()
            ren.SetBackground(0.07, 0.08, 0.09)
            rw.AddRenderer(ren)
            self._w2i = vtkWindowToImageFilter()
            self._w2i.SetInput(rw)
            self._w2i.ReadFrontBufferOff()
            self._w2i.ShouldRerenderOff()
            self.renderer, self.render_window = ren, rw
            if self._setup is not None:
                self._setup()
            self._running = True               # before start() returns: call() works at once
        except Exception as exc:               # noqa: BLE001 - said in the 3D panel, never raised
            self.error = f"{exc}" if isinstance(exc, RuntimeError) else f"{type(exc).__name__}: {exc}"
            log.exception("3D view: no offscreen OpenGL window")
        finally:
            self._ready.set()
        if self.error is not None:
            self._fail(self.error)
            return
        try:
            self._loop()
        except BaseException as exc:           # noqa: BLE001 - the view is dead: say so over it
            self.error = f"stopped: {type(exc).__name__}: {exc}"
            log.exception("3D view: the scene thread ended")
            self._fail(self.error)
        finally:
            self._running = False
            try:
                self.render_window.Finalize()  # with the context current: the props' GL resources go
                self.renderer.RemoveAllViewProps()
            except Exception:                  # noqa: BLE001 - closing: nothing left to tell
                log.exception("3D view: finalising the window")

    def _loop(self) -> None:
        while True:
            with self._cv:
                while True:
                    if self._stopping:
                        return
                    if self._tasks:
                        break
                    wait = self._last + self.min_interval_s - time.perf_counter()
                    if self._want and wait <= 0 and not self._paused:
                        break
                    self._cv.wait(None if not self._want or self._paused else wait)
                tasks = list(self._tasks)
                self._tasks.clear()
            for fn in tasks:
                try:
                    fn()
                except Exception:              # noqa: BLE001 - one bad update must not end the view
                    log.exception("3D view: a scene update failed")
            with self._cv:
                due = self._want and not self._paused and time.perf_counter() - self._last >= self.min_interval_s
            if due:
                try:
                    self._render()
                except Exception as exc:       # noqa: BLE001 - said over the last frame
                    self.failures += 1
                    log.exception("3D view: a frame failed")
                    self._fail(f"a frame failed: {type(exc).__name__}: {exc}")

    def _render(self) -> np.ndarray:
        with self._cv:
            size = self._size
            self._want = False                 # this frame answers every request so far
        if size != self._sized:
            self._sized = size
            self.render_window.SetSize(*size)
        self._last = t0 = time.perf_counter()
        self.renderer.ResetCameraClippingRange()   # items added since the camera moved are not clipped
        self.render_window.Render()
        self._w2i.Modified()
        self._w2i.Update()                     # releases the GIL while llvmpipe finishes the frame
        img = self._w2i.GetOutput()
        w, h, _ = img.GetDimensions()
        from vtkmodules.util.numpy_support import vtk_to_numpy

        a = vtk_to_numpy(img.GetPointData().GetScalars()).reshape(h, w, -1)[::-1, :, :3]
        frame = np.ascontiguousarray(a)        # VTK's rows start at the bottom
        self.renders += 1
        self.failures = 0
        self.longest_render_ms = max(self.longest_render_ms, (time.perf_counter() - t0) * 1e3)
        self._on_frame(frame)
        return frame
