"""3D scene items: detector corners in the CT frame and the texture's orientation (VTK's rows
start at the bottom: an image seen from its source must look as it does in the 2D panel)."""

import numpy as np

from console.app import make_app
from console.panels.view3d import View3D
from console.screenshot import vtk_pixels
from engine.geometry import intrinsics, look_at
from engine.presentation import frustum


def test_texture_seen_from_the_source_is_upright(qtbot):
    make_app()
    v = View3D()
    qtbot.addWidget(v)
    v.resize(400, 400)
    v.show()
    v.start()
    K = intrinsics(500.0, 49.5, 49.5)
    T = look_at([0, 0, -800], [0, 0, 200], up_hint=[0, 1, 0])
    img = np.zeros((100, 100), np.uint8)
    img[:50, :50] = 255                           # top-left quadrant bright, as displayed
    v.set_shot("ap", frustum(T, K, 100, 100, 1000.0), img)
    cam = v.renderer.GetActiveCamera()
    cam.SetPosition(*T.t)                          # look from the source along the principal ray
    cam.SetFocalPoint(*(T @ np.array([0.0, 0, 1000.0])))
    cam.SetViewUp(*(-T.R[:, 1]))                   # image rows (+y) point down on screen
    cam.SetViewAngle(2 * np.degrees(np.arctan(55 / 500)))
    v.renderer.ResetCameraClippingRange()
    a = vtk_pixels(v.render_window).mean(axis=2)
    h, w = a.shape
    q = {"tl": a[: h // 2, : w // 2].mean(), "tr": a[: h // 2, w // 2:].mean(),
         "bl": a[h // 2:, : w // 2].mean(), "br": a[h // 2:, w // 2:].mean()}
    assert q["tl"] > 100 and max(q["tr"], q["bl"], q["br"]) < 60, q
    assert "shot:ap" in v.item_keys()
    v.close_vtk()


def test_texture_seen_from_behind_the_detector_is_not_drawn(qtbot):
    """From behind its detector an image would be mirrored (left for right) and would hide the
    bone from a camera on that side: only the source's side shows it, the frustum stays."""
    make_app()
    v = View3D()
    qtbot.addWidget(v)
    v.resize(400, 400)
    v.show()
    v.start()
    K = intrinsics(500.0, 49.5, 49.5)
    T = look_at([0, 0, -800], [0, 0, 200], up_hint=[0, 1, 0])
    img = np.full((100, 100), 255, np.uint8)
    v.set_shot("ap", frustum(T, K, 100, 100, 1000.0), img)
    cam = v.renderer.GetActiveCamera()

    def seen_from(z):
        cam.SetPosition(0.0, 0.0, z)
        cam.SetFocalPoint(0.0, 0.0, 200.0)
        cam.SetViewUp(0.0, -1.0, 0.0)
        cam.SetViewAngle(20.0)
        v.renderer.ResetCameraClippingRange()
        a = vtk_pixels(v.render_window).mean(axis=2)
        h, w = a.shape
        return a[h // 2 - 20: h // 2 + 20, w // 2 - 20: w // 2 + 20].mean()

    assert seen_from(-800.0) > 150                  # from the source: the image, bright
    assert seen_from(1200.0) < 40                   # from behind the detector: the background
    v.close_vtk()


def test_cannula_moves_and_takes_the_verdict_colour_in_place(qtbot):
    """The cannula is built once: a move or a verdict flip changes the same actors (no new
    actors, mappers or shaders per tracker update), and the frame shows the new place and colour."""
    from console.panels.scene3d import TRAJECTORY_RGB

    make_app()
    v = View3D()
    qtbot.addWidget(v)
    v.resize(400, 400)
    v.show()
    v.start()
    cam = v.renderer.GetActiveCamera()
    cam.SetPosition(0.0, 0.0, 800.0)             # looking down -z at the x-y plane, +y up on screen
    cam.SetFocalPoint(0.0, 0.0, 0.0)
    cam.SetViewUp(0.0, 1.0, 0.0)
    cam.SetViewAngle(30.0)
    v.renderer.ResetCameraClippingRange()
    actors = tuple(v.cannula.actors)

    def line_rows(rgb):
        """Rows of the frame where the trajectory's colour shows, right of the centre."""
        a = vtk_pixels(v.render_window).astype(int)
        h, w = a.shape[:2]
        want = np.array(rgb) * 255
        hit = np.all(np.abs(a[..., :3] - want) < 40, axis=2)
        hit[:, : w // 2 + 10] = False               # the line runs ahead of the tip, to +x (right)
        return np.nonzero(hit.any(axis=1))[0], h

    assert not v.cannula_shown()
    v.set_cannula(np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    v.set_trajectory_colour("amber")
    v.render()
    rows, h = line_rows(TRAJECTORY_RGB["amber"])
    assert len(rows) and abs(rows.mean() - h / 2) < 4            # at y = 0: the middle row
    assert not len(line_rows(TRAJECTORY_RGB["green"])[0])
    v.set_cannula(np.array([0.0, 60.0, 0.0]), np.array([1.0, 0.0, 0.0]))    # 60 mm up (+y)
    v.set_trajectory_colour("green")
    v.render()
    rows, h = line_rows(TRAJECTORY_RGB["green"])
    assert len(rows) and rows.mean() < h / 2 - 20                 # above the middle now
    assert not len(line_rows(TRAJECTORY_RGB["amber"])[0])
    assert tuple(v.cannula.actors) == actors                      # the same actors throughout
    v.set_cannula(None, None)
    v.render()
    assert not v.cannula_shown() and not len(line_rows(TRAJECTORY_RGB["green"])[0])
    v.close_vtk()
