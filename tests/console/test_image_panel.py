"""Image panel geometry: a pixel (u, v) and an overlay point (u, v) land on the same screen pixel."""

import numpy as np
import pytest
from PySide6.QtCore import QPointF

from console.app import make_app
from console.panels.image_panel import ImagePanel
from engine.augmentation import TrajectoryOverlay


def qimage_to_array(qimg):
    from PySide6.QtGui import QImage

    q = qimg.convertToFormat(QImage.Format.Format_RGB888)
    w, h = q.width(), q.height()
    buf = np.frombuffer(q.constBits(), np.uint8, count=q.bytesPerLine() * h).reshape(h, q.bytesPerLine())
    return buf[:, : 3 * w].reshape(h, w, 3).copy()


@pytest.fixture
def panel(qtbot):
    make_app()
    p = ImagePanel("AP")
    qtbot.addWidget(p)
    p.resize(700, 700)
    p.show()
    qtbot.waitExposed(p)
    return p


def screen_pos(panel, u, v):
    """Where image pixel centre (u, v) is drawn, in the graphics widget's pixels."""
    scene = panel.vb.mapViewToScene(QPointF(u, v))
    pt = panel.glw.viewportTransform().map(scene)       # exact (mapFromScene rounds to whole pixels)
    return np.array([pt.x(), pt.y()], float) - 0.5     # pixel centres of the grab are at +0.5


def test_bright_pixel_is_drawn_at_its_row_and_column(panel, qtbot):
    img = np.zeros((64, 80), np.uint8)
    img[40, 20] = 255                       # row 40, column 20: (u, v) = (20, 40)
    panel.set_image(img)
    qtbot.wait(50)
    a = qimage_to_array(panel.glw.grab().toImage())
    r = panel.vb.sceneBoundingRect()                # the image's view (the W/L strip beside it)
    a[:, int(r.right()):] = 0
    ys, xs = np.nonzero(a.min(axis=2) > 200)
    assert len(xs) > 0
    centroid = np.array([xs.mean(), ys.mean()])
    assert np.linalg.norm(centroid - screen_pos(panel, 20, 40)) <= 1.0
    # and it is left of and below the centre, as (u, v) = (20, 40) in an 80 x 64 image is
    c = screen_pos(panel, 39.5, 31.5)
    assert centroid[0] < c[0] and centroid[1] > c[1]


def test_overlay_line_passes_through_the_pixel_it_names(panel, qtbot):
    img = np.zeros((64, 80), np.uint8)
    img[40, 20] = 255
    panel.set_image(img)
    axis = np.column_stack([np.linspace(20, 70, 20), np.full(20, 40.0)])
    ov = TrajectoryOverlay(tip=np.array([20.0, 40.0]), axis=axis, axis_s=np.linspace(0, 50, 20),
                           ticks_s=np.array([10.0]), ticks_uv=np.array([[30.0, 40.0]]),
                           ticks_normal=np.array([[0.0, 1.0]]), screw_ends={}, visible=True)
    panel.set_overlay(ov)
    qtbot.wait(50)
    a = qimage_to_array(panel.glw.grab().toImage()).astype(int)
    cyan = (a[..., 0] < 60) & (a[..., 1] > 180) & (a[..., 2] > 200)
    ys, xs = np.nonzero(cyan)
    expect = screen_pos(panel, 45, 40)          # half-way along the axis
    near = np.abs(xs - expect[0]) < 3
    assert near.any()
    assert abs(ys[near].mean() - expect[1]) <= 1.0
    assert panel.overlay_visible()
    panel.set_overlay(None)
    assert not panel.overlay_visible()


def test_orientation_labels_and_banner(panel):
    panel.set_image(np.zeros((32, 32), np.uint8))
    panel.set_orientation({"top": "S", "bottom": "I", "left": "R", "right": "L"})
    assert panel.orientation() == {"top": "S", "bottom": "I", "left": "R", "right": "L"}
    panel.set_banner("Marker CarmToTracker stale — preview frozen")
    assert panel.banner.isVisible() and "stale" in panel.banner.text()
    panel.set_banner(None)
    assert not panel.banner.isVisible()


def test_the_histogram_follows_a_live_image_at_most_hist_hz_and_ends_on_the_last(panel, qtbot):
    """A live preview changes 30-60 times a second: the window/level strip's histogram is
    recomputed at most HIST_HZ times a second, never in the event-loop turn that paints a
    new image, and always ends on the image shown last."""
    from console.panels import image_panel as ip

    calls = []
    real = panel.hist.imageChanged
    panel.hist.imageChanged = lambda **kw: (calls.append(1), real(**kw))
    dark = np.full((64, 64), 20, np.uint8)
    bright = np.full((64, 64), 230, np.uint8)
    panel.set_image(dark)
    assert len(calls) == 0                              # not in the turn that paints the image ...
    qtbot.waitUntil(lambda: len(calls) == 1, timeout=500)     # ... but in the next

    def peak():
        x, y = panel.hist.plot.getData()
        return float(x[int(np.argmax(y))])

    assert abs(peak() - 20) < 10
    for _ in range(20):                                  # 20 live frames inside one interval
        panel.set_image(bright)
    assert len(calls) == 1 and abs(peak() - 20) < 10     # not recomputed 20 times
    qtbot.waitUntil(lambda: len(calls) == 2, timeout=int(3000 / ip.HIST_HZ))
    assert abs(peak() - 230) < 10                        # the last image's histogram
    qtbot.wait(int(2000 / ip.HIST_HZ))
    assert len(calls) == 2                               # nothing new: no more work


def test_an_image_shown_right_after_a_clear_keeps_its_full_window(panel, qtbot):
    """Regression (seen in the autopilot's screenshots): a shot shown while the histogram
    was deferred took the strip's stale (0, 1) region as its levels and was drawn white."""
    img = (np.add.outer(np.arange(128), np.arange(128)) % 256).astype(np.uint8)
    panel.set_image(img)
    panel.clear_image()
    panel.set_image(img)                                # within the deferral after the clear
    qtbot.wait(int(3000 / 2.0))
    assert tuple(float(v) for v in panel.image_item.levels) == (0.0, 255.0)
    assert panel._user_levels is None                   # nobody set a window/level
    shot = qimage_to_array(panel.glw.grab().toImage()).astype(int)
    drawn = shot[shot.sum(-1) > 3 * 12]                 # the image's pixels, not the background
    assert (drawn.min(-1) > 250).mean() < 0.2           # a ramp, not a white square


def test_a_window_level_the_operator_set_stays_for_the_next_image(panel, qtbot):
    img = (np.add.outer(np.arange(128), np.arange(128)) % 256).astype(np.uint8)
    panel.set_image(img)
    panel.hist.region.setRegion((60, 120))              # as a drag on the strip ends
    assert panel._user_levels == (60, 120)
    panel.set_image(img[::-1])
    qtbot.wait(int(3000 / 2.0))
    assert tuple(float(v) for v in panel.image_item.levels) == (60.0, 120.0)
    panel.reset_view()
    assert panel._user_levels is None


def test_a_coarse_frame_covers_the_full_frames_field_and_keeps_the_zoom(panel, qtbot):
    """The live preview alternates full (64²) and coarse (32²) frames of the same field: a
    coarse pixel's centre is drawn where the full frame's 2×2 pixels it stands for are, the
    labels stay, and a zoom the operator chose survives the alternation."""
    full = np.zeros((64, 64), np.uint8)
    full[40:42, 10:12] = 255                    # the 2×2 block a coarse pixel (5, 20) stands for
    coarse = np.zeros((32, 32), np.uint8)
    coarse[20, 5] = 255
    panel.set_image(full, extent=(64, 64))
    panel.set_orientation({"top": "S", "bottom": "I", "left": "R", "right": "L"})
    label_pos = panel._labels["right"].pos()
    panel.vb.setRange(xRange=(0, 32), yRange=(20, 52), padding=0)          # the operator zooms in
    qtbot.wait(50)
    zoomed = panel.vb.viewRange()
    for img in (coarse, full, coarse):
        panel.set_image(img, extent=(64, 64))
        qtbot.wait(30)
        assert np.allclose(panel.vb.viewRange(), zoomed)                   # still zoomed in
        assert panel._labels["right"].pos() == label_pos
    grab = qimage_to_array(panel.glw.grab().toImage())[..., 0].astype(float)
    # the coarse pixel (5, 20) spans full-frame pixels u 10..11, v 40..41: its centre (10.5, 40.5)
    x, y = np.round(screen_pos(panel, 10.5, 40.5)).astype(int)
    assert grab[y, x] > 200
    x, y = np.round(screen_pos(panel, 5.0, 20.0)).astype(int)              # where it would sit unscaled
    assert grab[y, x] < 50


def _overlay(tip, screws):
    axis = np.column_stack([np.linspace(tip[0], tip[0] + 40, 20), np.full(20, float(tip[1]))])
    return TrajectoryOverlay(tip=np.array(tip, float), axis=axis, axis_s=np.linspace(0, 40, 20),
                             ticks_s=np.array([10.0]), ticks_uv=axis[5:6], ticks_normal=np.array([[0.0, 1.0]]),
                             screw_ends=screws, visible=True)


def _yellow(panel):
    from console.panels.image_panel import TIP_COLOR

    a = qimage_to_array(panel.glw.grab().toImage()).astype(int)
    ys, xs = np.nonzero(np.all(np.abs(a - np.array(TIP_COLOR)) < 30, axis=2))
    return xs, ys


def test_tip_marker_sits_on_its_pixel_and_keeps_its_size_when_zoomed(panel, qtbot):
    """The tip is drawn centred on the pixel the engine names, 14 screen pixels across at any
    zoom (a marker that grew with the zoom would hide what it points at)."""
    panel.set_image(np.zeros((64, 80), np.uint8))
    panel.set_overlay(_overlay((20.0, 40.0), {}))
    qtbot.wait(50)
    xs, ys = _yellow(panel)
    assert len(xs) > 50
    assert np.linalg.norm([xs.mean(), ys.mean()] - screen_pos(panel, 20, 40)) <= 1.0
    width = xs.max() - xs.min() + 1
    assert 11 <= width <= 16
    panel.vb.scaleBy((0.5, 0.5), center=QPointF(20, 40))            # zoom in 2x about the tip
    qtbot.wait(50)
    xs, ys = _yellow(panel)
    assert np.linalg.norm([xs.mean(), ys.mean()] - screen_pos(panel, 20, 40)) <= 1.0
    assert abs((xs.max() - xs.min() + 1) - width) <= 1


def test_screw_numbers_only_where_the_marks_stand_apart(panel):
    panel.set_image(np.zeros((200, 200), np.uint8))
    tr = panel.trajectory
    panel.set_overlay(_overlay((20.0, 40.0), {60: np.array([80.0, 40.0]), 90: np.array([110.0, 40.0])}))
    assert all(tr.screws[L].isVisible() and tr.numbers[L].isVisible() for L in (60, 90))
    assert tr.screws[90].pos().x() == 110.0 and tr.screws[90].pos().y() == 40.0
    # seen end-on (teardrop): the marks coincide: drawn, without their numbers
    panel.set_overlay(_overlay((20.0, 40.0), {60: np.array([80.0, 40.0]), 90: np.array([82.0, 41.0])}))
    assert all(tr.screws[L].isVisible() and not tr.numbers[L].isVisible() for L in (60, 90))
    # a length behind the source (NaN) or absent: its mark is not drawn
    panel.set_overlay(_overlay((20.0, 40.0), {60: np.array([80.0, 40.0]), 90: np.array([np.nan, np.nan])}))
    assert tr.screws[60].isVisible() and not tr.screws[90].isVisible()


def test_an_overlay_that_did_not_move_repaints_nothing(panel):
    """Tracker noise under a quarter of an image pixel does not redraw four large panels; a
    move of a pixel does, and so does a change of colour."""
    panel.set_image(np.zeros((200, 200), np.uint8))
    calls = []
    real = panel.trajectory.axis.setPath
    panel.trajectory.axis.setPath = lambda p: (calls.append(1), real(p))
    panel.set_overlay(_overlay((20.0, 40.0), {}))
    assert len(calls) == 1
    panel.set_overlay(_overlay((20.1, 40.1), {}))            # 0.1 px: the same drawing
    assert len(calls) == 1 and panel.overlay_axis()[0, 0] == 20.0
    panel.set_overlay(_overlay((21.0, 40.0), {}))            # 1 px: redrawn
    assert len(calls) == 2 and panel.overlay_axis()[0, 0] == 21.0
    pen0 = panel.trajectory.axis.pen().color().getRgb()
    panel.set_overlay(_overlay((21.0, 40.0), {}), colour="red")
    assert panel.trajectory.axis.pen().color().getRgb() != pen0
    panel.set_overlay(None)
    assert panel.overlay_axis() is None and not panel.overlay_visible()
    panel.set_overlay(_overlay((21.0, 40.0), {}))            # shown again after hiding: drawn
    assert panel.overlay_visible() and panel.trajectory.axis.isVisible()
