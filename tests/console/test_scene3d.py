"""3D scene items: detector corners in the CT frame and the texture's orientation (VTK's rows
start at the bottom: an image seen from its source must look as it does in the 2D panel)."""

import numpy as np
import pytest

from console.app import make_app
from console.panels.view3d import View3D
from engine.geometry import intrinsics, look_at
from engine.presentation import frustum


def _started_view(qtbot, size=(400, 300)):
    make_app()
    v = View3D()
    qtbot.addWidget(v)
    v.resize(*size)
    v.show()
    assert v.start()
    return v


def test_texture_seen_from_the_source_is_upright(qtbot):
    v = _started_view(qtbot, (400, 400))
    K = intrinsics(500.0, 49.5, 49.5)
    T = look_at([0, 0, -800], [0, 0, 200], up_hint=[0, 1, 0])
    img = np.zeros((100, 100), np.uint8)
    img[:50, :50] = 255                           # top-left quadrant bright, as displayed
    v.set_shot("ap", frustum(T, K, 100, 100, 1000.0), img)

    def look(ren):
        cam = ren.GetActiveCamera()
        cam.SetPosition(*T.t)                          # look from the source along the principal ray
        cam.SetFocalPoint(*(T @ np.array([0.0, 0, 1000.0])))
        cam.SetViewUp(*(-T.R[:, 1]))                   # image rows (+y) point down on screen
        cam.SetViewAngle(2 * np.degrees(np.arctan(55 / 500)))
        ren.ResetCameraClippingRange()

    v.call(look)
    a = v.pixels().mean(axis=2)
    h, w = a.shape
    q = {"tl": a[: h // 2, : w // 2].mean(), "tr": a[: h // 2, w // 2:].mean(),
         "bl": a[h // 2:, : w // 2].mean(), "br": a[h // 2:, w // 2:].mean()}
    assert q["tl"] > 100 and max(q["tr"], q["bl"], q["br"]) < 60, q
    assert "shot:ap" in v.item_keys()
    v.close_vtk()


def test_texture_seen_from_behind_the_detector_is_not_drawn(qtbot):
    """From behind its detector an image would be mirrored (left for right) and would hide the
    bone from a camera on that side: only the source's side shows it, the frustum stays."""
    v = _started_view(qtbot, (400, 400))
    K = intrinsics(500.0, 49.5, 49.5)
    T = look_at([0, 0, -800], [0, 0, 200], up_hint=[0, 1, 0])
    img = np.full((100, 100), 255, np.uint8)
    v.set_shot("ap", frustum(T, K, 100, 100, 1000.0), img)

    def seen_from(z):
        def look(ren):
            cam = ren.GetActiveCamera()
            cam.SetPosition(0.0, 0.0, z)
            cam.SetFocalPoint(0.0, 0.0, 200.0)
            cam.SetViewUp(0.0, -1.0, 0.0)
            cam.SetViewAngle(20.0)
            ren.ResetCameraClippingRange()

        v.call(look)
        a = v.pixels().mean(axis=2)
        h, w = a.shape
        return a[h // 2 - 20: h // 2 + 20, w // 2 - 20: w // 2 + 20].mean()

    assert seen_from(-800.0) > 150                  # from the source: the image, bright
    assert seen_from(1200.0) < 40                   # from behind the detector: the background
    v.close_vtk()


def test_cannula_moves_and_takes_the_verdict_colour_in_place(qtbot):
    """The cannula is built once: a move or a verdict flip changes the same actors (no new
    actors, mappers or shaders per tracker update), and the frame shows the new place and colour."""
    from console.panels.scene3d import TRAJECTORY_RGB

    v = _started_view(qtbot, (400, 400))

    def look(ren):
        cam = ren.GetActiveCamera()
        cam.SetPosition(0.0, 0.0, 800.0)             # looking down -z at the x-y plane, +y up on screen
        cam.SetFocalPoint(0.0, 0.0, 0.0)
        cam.SetViewUp(0.0, 1.0, 0.0)
        cam.SetViewAngle(30.0)
        ren.ResetCameraClippingRange()

    v.call(look)
    actors = tuple(v.cannula.actors)

    def line_rows(rgb):
        """Rows of the frame where the trajectory's colour shows, right of the centre."""
        a = v.pixels().astype(int)
        h, w = a.shape[:2]
        want = np.array(rgb) * 255
        hit = np.all(np.abs(a[..., :3] - want) < 40, axis=2)
        hit[:, : w // 2 + 10] = False               # the line runs ahead of the tip, to +x (right)
        return np.nonzero(hit.any(axis=1))[0], h

    assert not v.cannula_shown()
    v.set_cannula(np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    v.set_trajectory_colour("amber")
    rows, h = line_rows(TRAJECTORY_RGB["amber"])
    assert len(rows) and abs(rows.mean() - h / 2) < 4            # at y = 0: the middle row
    assert not len(line_rows(TRAJECTORY_RGB["green"])[0])
    v.set_cannula(np.array([0.0, 60.0, 0.0]), np.array([1.0, 0.0, 0.0]))    # 60 mm up (+y)
    v.set_trajectory_colour("green")
    rows, h = line_rows(TRAJECTORY_RGB["green"])
    assert len(rows) and rows.mean() < h / 2 - 20                 # above the middle now
    assert not len(line_rows(TRAJECTORY_RGB["amber"])[0])
    assert tuple(v.cannula.actors) == actors                      # the same actors throughout
    v.set_cannula(None, None)
    assert not v.cannula_shown() and not len(line_rows(TRAJECTORY_RGB["green"])[0])
    v.close_vtk()


def test_frames_come_from_the_scene_thread_and_the_widget_paints_them(qtbot):
    """The scene is rendered on its own thread, at the widget's size; the widget shows the
    frame it was sent (a grab of the widget is that frame)."""
    import threading

    v = _started_view(qtbot)
    seen = []
    v.call(lambda ren: seen.append(threading.current_thread().name))
    assert seen == ["scene-3d"] and threading.current_thread().name != "scene-3d"
    K = intrinsics(500.0, 49.5, 49.5)
    T = look_at([0, 0, -800], [0, 0, 200], up_hint=[0, 1, 0])
    v.set_shot("ap", frustum(T, K, 100, 100, 1000.0), np.full((100, 100), 255, np.uint8))
    v.set_preset("AP")
    frame = v.pixels()
    assert frame.shape[:2] == (v.height() * v.devicePixelRatio(), v.width() * v.devicePixelRatio())
    qtbot.waitUntil(lambda: v._frame_array is not None and np.array_equal(v._frame_array, frame), timeout=5000)
    from tests.console.test_image_panel import qimage_to_array

    shown = qimage_to_array(v.grab().toImage())
    assert shown.shape == frame.shape and np.abs(shown.astype(int) - frame.astype(int)).mean() < 2.0
    v.close_vtk()
    assert not v.scene.alive()


def test_the_gui_thread_never_waits_for_a_frame(qtbot):
    """Scene updates and frame requests return at once even while the scene thread is busy
    (here: held inside a task until the test lets it go; waiting for it would hang the test)."""
    import threading

    v = _started_view(qtbot)
    hold, inside = threading.Event(), threading.Event()
    v.scene.post(lambda: (inside.set(), hold.wait(10)))
    assert inside.wait(5)
    v.set_cannula(np.zeros(3), np.array([1.0, 0.0, 0.0]))
    v.set_trajectory_colour("red")
    v.set_bone_visible(False)
    v.request_render()
    v.render()
    assert v.cannula_shown() and v.item_keys() == []
    hold.set()
    assert v.call(lambda ren: v.cannula.colour) == "red"       # applied, in order, once free
    v.close_vtk()


def test_dragging_rotates_the_camera_about_its_focal_point_and_the_wheel_zooms(qtbot):
    from PySide6.QtCore import QPoint, QPointF, Qt
    from PySide6.QtGui import QWheelEvent
    from PySide6.QtTest import QTest
    from PySide6.QtWidgets import QApplication

    v = _started_view(qtbot)
    v.set_preset("AP")

    def cam():
        return v.call(lambda ren: (np.array(ren.GetActiveCamera().GetPosition()),
                                   np.array(ren.GetActiveCamera().GetFocalPoint())))

    pos0, fp0 = cam()
    QTest.mousePress(v, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, QPoint(100, 100))
    QTest.mouseMove(v, QPoint(160, 100))
    QTest.mouseRelease(v, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, QPoint(160, 100))
    pos1, fp1 = cam()
    assert np.allclose(fp1, fp0)                                            # about the focal point
    assert abs(np.linalg.norm(pos1 - fp1) - np.linalg.norm(pos0 - fp0)) < 1e-6 * np.linalg.norm(pos0 - fp0) + 1e-6
    cos = np.dot(pos1 - fp1, pos0 - fp0) / np.linalg.norm(pos1 - fp1) / np.linalg.norm(pos0 - fp0)
    assert abs(np.degrees(np.arccos(np.clip(cos, -1, 1))) - 60 * 0.4) < 1.0    # 60 px at 0.4°/px
    ev = QWheelEvent(QPointF(100, 100), QPointF(v.mapToGlobal(QPoint(100, 100))), QPoint(0, 0), QPoint(0, 120),
                     Qt.MouseButton.NoButton, Qt.KeyboardModifier.NoModifier, Qt.ScrollPhase.NoScrollPhase, False)
    QApplication.sendEvent(v, ev)
    pos2, fp2 = cam()
    assert np.linalg.norm(pos2 - fp2) < np.linalg.norm(pos1 - fp1) / 1.05     # one notch closer
    v.close_vtk()


def test_no_offscreen_opengl_says_so_in_the_panel_and_nothing_hangs(qtbot, monkeypatch):
    from console.panels import scene_thread

    def broken():
        raise RuntimeError("no EGL or OSMesa display")

    monkeypatch.setattr(scene_thread, "offscreen_window", broken)
    make_app()
    v = View3D()
    qtbot.addWidget(v)
    v.resize(300, 200)
    v.show()
    assert v.start() is False
    assert "no EGL or OSMesa display" in v.scene.error
    v.set_cannula(np.zeros(3), np.array([1.0, 0.0, 0.0]))      # updates are dropped, not waited on
    v.request_render()
    with pytest.raises(RuntimeError, match="not running"):
        v.pixels()
    from console.screenshot import grab_window

    assert grab_window(v, [v]).width() >= 300                 # a screenshot still comes
    v.close_vtk()


@pytest.fixture
def view(qtbot):
    """A started 3D view, closed after the test whatever its outcome (no leaked scene thread)."""
    v = _started_view(qtbot)
    yield v
    v.close_vtk()


def test_a_scene_change_brings_its_own_frame(view, qtbot):
    """Removing a shot or moving the patient marker shows in the panel without anything else
    asking for a frame (a stale frustum of the other side must not stay on screen)."""
    v = view
    K = intrinsics(500.0, 49.5, 49.5)
    T = look_at([0, 0, -800], [0, 0, 200], up_hint=[0, 1, 0])
    v.set_shot("ap", frustum(T, K, 100, 100, 1000.0), np.full((100, 100), 255, np.uint8))
    v.set_preset("AP")
    with_shot = v.pixels()
    qtbot.waitUntil(lambda: v._frame_array is not None and np.array_equal(v._frame_array, with_shot), timeout=5000)
    v.clear_shot("ap")
    qtbot.waitUntil(lambda: not np.array_equal(v._frame_array, with_shot), timeout=3000)
    assert np.array_equal(v._frame_array, v.pixels())          # what is shown is the scene now
    before = v._frame_array
    v.set_patient_marker(np.eye(4))
    qtbot.waitUntil(lambda: not np.array_equal(v._frame_array, before), timeout=3000)


def test_a_failing_frame_is_said_over_the_last_one(view, qtbot):
    """A frozen 3D picture must not pass for a live one: when frames fail, the panel says so
    over the last frame; the next good frame takes the warning away."""
    from tests.console.test_image_panel import qimage_to_array

    v = view
    v.set_preset("AP")
    v.pixels()
    qtbot.waitUntil(lambda: v.frames_shown > 0, timeout=5000)

    def warned():
        """The share of the top band in the warning's orange (its text is white)."""
        a = qimage_to_array(v.grab().toImage())[2:40, :].reshape(-1, 3).astype(int)
        return float(np.mean(np.all(np.abs(a - (213, 94, 0)) < 25, axis=1)))

    assert warned() < 0.05
    reader = v.call(lambda ren: v.scene._w2i)
    v.scene.post(lambda: setattr(v.scene, "_w2i", None), render=True)       # the next frame raises
    qtbot.waitUntil(lambda: v.scene.failures > 0 and v.error_text is not None, timeout=5000)
    qtbot.wait(50)
    assert warned() > 0.5
    v.scene.post(lambda: setattr(v.scene, "_w2i", reader), render=True)
    qtbot.waitUntil(lambda: v.scene.failures == 0 and v.error_text is None, timeout=5000)
    qtbot.wait(50)
    assert warned() < 0.05


def test_a_hidden_panel_renders_nothing_until_shown(view, qtbot):
    v = view
    v.pixels()
    v.hide()
    n = v.renders
    for _ in range(5):
        v.request_render()
        qtbot.wait(60)
    qtbot.wait(400)
    assert v.renders == n
    v.show()
    qtbot.waitUntil(lambda: v.renders > n, timeout=3000)


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="per-thread nice is Linux's")
def test_the_scene_thread_and_its_software_renderer_run_at_background_priority(qtbot):
    import os
    import threading

    from engine import thread_priority as tp

    def pipes():
        found = set()
        for t in os.listdir("/proc/self/task"):
            try:                                           # a thread may end between the list and the read
                with open(f"/proc/self/task/{t}/comm") as f:
                    if f.read().startswith("llvmpipe"):
                        found.add(int(t))
            except OSError:
                pass
        return found

    before = pipes()
    tp.configure(7)
    v = None
    try:
        v = _started_view(qtbot)
        tid = v.call(lambda ren: threading.get_native_id())
        base = tp.thread_nice()
        assert tp.thread_nice(tid) == min(19, base + 7)
        mine = pipes() - before                        # the renderer's threads for this view's context
        assert all(tp.thread_nice(t) == min(19, base + 7) for t in mine), {t: tp.thread_nice(t) for t in mine}
    finally:
        tp.configure(0)
        if v is not None:
            v.close_vtk()


def test_no_working_opengl_is_an_error_not_a_crash(tmp_path):
    """EGL with no vendor library and no OSMesa: rendering into such a window segfaults VTK;
    the window is checked first, so the caller gets an error it can show (or a window that works)."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    env["__EGL_VENDOR_LIBRARY_FILENAMES"] = str(tmp_path / "none.json")
    code = ("from console.panels.scene_thread import offscreen_window\n"
            "try:\n    rw, name = offscreen_window(); print('WINDOW', name, rw.GetInitialized())\n"
            "except RuntimeError as e:\n    print('ERROR', e)\n")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120,
                       cwd=str(__import__("pathlib").Path(__file__).resolve().parents[2]))
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    out = r.stdout.strip().splitlines()[-1]
    assert out.startswith("ERROR no offscreen OpenGL window") or out.endswith(" 1"), out
