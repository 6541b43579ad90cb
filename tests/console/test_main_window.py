"""The console shell: title notice, 3D bone surface really rendered, camera presets, banners."""

from pathlib import Path

import numpy as np
import pytest

from console.app import make_app
from console.main_window import MainWindow
from console.screenshot import grab_window
from console.vtk_util import bone_surface, polydata_points
from engine.config import load_config
from engine.ct.source import LoadedCT
from engine.ct.volume import Volume

ROOT = Path(__file__).resolve().parents[2]


def ellipsoid_volume():
    """An ellipsoid of 'bone' centred at LPS (10, -20, 30), semi-axes 50/30/40 mm, 2 mm voxels."""
    i, j, k = np.mgrid[0:60, 0:40, 0:50].astype(float)
    aff = np.diag([2.0, 2.0, 2.0, 1.0])
    aff[:3, 3] = [10 - 59, -20 - 39, 30 - 49]
    xyz = np.stack([i, j, k], -1) @ aff[:3, :3].T + aff[:3, 3]
    d = ((xyz - [10, -20, 30]) / [50, 30, 40]) ** 2
    hu = np.where(d.sum(-1) < 1, 900.0, -1000.0).astype(np.float32)
    return Volume(hu, aff)


@pytest.fixture
def window(qtbot):
    make_app()
    w = MainWindow(load_config(ROOT / "config" / "default.yaml"))
    qtbot.addWidget(w)
    w.show()
    w.view3d.start()
    yield w
    w.view3d.close_vtk()


def window_at(qtbot, size):
    """The main window shown at ``size`` (w, h) with the scale the console gives that height."""
    make_app()
    w = MainWindow(load_config(ROOT / "config" / "default.yaml"))
    qtbot.addWidget(w)
    w.show()
    w.resize(*size)
    w.apply_scale(round(max(0.6, min(1.6, size[1] / 1080.0)), 2))
    return w


def test_title_says_research_use_only(window):
    assert "Research use only" in window.windowTitle()


def test_bone_surface_lies_in_lps_where_the_bone_is():
    vol = ellipsoid_volume()
    pts = polydata_points(bone_surface(vol.hu, vol.affine, 200.0, max_voxel_mm=2.0))
    assert len(pts) > 100
    # every surface point lies near the ellipsoid's surface, in LPS mm (affine applied)
    d = np.sqrt((((pts - [10, -20, 30]) / [50, 30, 40]) ** 2).sum(1))
    assert np.abs(d - 1).max() < 0.1
    assert np.allclose(pts.mean(0), [10, -20, 30], atol=2.0)


def test_3d_view_renders_the_surface(window, qtbot):
    before = window.view3d.pixels()
    vol = ellipsoid_volume()
    window.on_ct_loaded(LoadedCT(vol, None, "test"))
    window.on_surface(bone_surface(vol.hu, vol.affine))
    after = window.view3d.pixels()
    assert before.reshape(-1, 3).std(0).max() < 1.0   # empty scene: uniform background
    assert after.reshape(-1, 3).std(0).max() > 10.0    # the bone is drawn
    # the bone is light on the dark background, roughly in the middle of the view
    h, w, _ = after.shape
    assert after[h // 2 - 10:h // 2 + 10, w // 2 - 10:w // 2 + 10].mean() > 100
    window.preset_buttons["Lateral"].click()
    lateral = window.view3d.pixels()
    assert np.abs(lateral.astype(int) - after.astype(int)).mean() > 1.0   # the camera moved
    shot = grab_window(window, [window.view3d])
    assert shot.width() == window.width()


def test_failed_ct_shows_the_reason(window):
    window.on_ct_failed("CT not loaded: /x/ct.nii.gz: file not found")
    assert window.banner.isVisible() and "file not found" in window.banner.text()


@pytest.mark.parametrize("size", [(1920, 1080), (1280, 800)])
def test_left_column_never_wider_than_its_view(qtbot, size):
    """The left column scrolls vertically only: a widget wider than it (a long verdict, four
    return buttons in a row) would clip every line beside it at the right edge."""
    from engine.procedure_events import AssessmentEvent

    w = window_at(qtbot, size)
    w.assessment.show_event(AssessmentEvent(t=0.0, side="left", kind="live", status="ok", verdict="tight",
                                            colour="amber", diameters_mm={"60": 8.1, "90": 8.1},
                                            narrowest_depth_mm={"60": 48.0, "90": 48.0},
                                            planned_diameter_mm=7.5))
    from engine.guidance import HINTS
    from engine.procedure_events import GuidanceEvent, JointDelta

    deltas = tuple(JointDelta(j, j.capitalize(), 57.6, "deg", 1.0, False, max(HINTS[j], key=len)) for j in HINTS)
    w.guidance.show_event(GuidanceEvent(t=0.0, side="left", view="teardrop", mode="target", status="ok", reason="",
                                        deltas=deltas, reached=False, joints_now=None, joints_target=None,
                                        joints_delta=None))       # the longest hints ("counter-clockwise seen ...")
    for b in w.return_buttons.values():
        b.show()
    qtbot.wait(50)
    content, view = w.left.widget(), w.left.viewport()
    assert content.minimumSizeHint().width() <= view.width(), (content.minimumSizeHint(), view.size())
    assert content.width() <= view.width()
    for b in w.return_buttons.values():          # each return button's text fits it
        assert b.fontMetrics().horizontalAdvance(b.text()) <= b.width(), (b.text(), b.width())


def test_stage_relayout_shows_every_panel_at_once(window):
    """Moving the panels between the large row and the strip reparents them, and Qt hides a
    reparented widget until the event loop comes round: without showing them again the
    stage would be blank for that moment (seen in the autopilot's screenshots)."""
    st = window.stage
    for focus in ("views", "hunting", "views"):
        st.set_focus(focus)
        assert all(p.isVisible() for p in st.panels.values()), focus       # no event processed in between
        assert window.view3d.isVisible()
    st.toggle_fullscreen("teardrop")
    assert st.panels["teardrop"].isVisible()
    st.toggle_fullscreen(None)
    assert all(p.isVisible() for p in st.panels.values())


@pytest.mark.parametrize("height", [1080, 800])
def test_header_step_name_is_never_clipped(window, qtbot, height):
    from console.panels.header import STEP_NAMES

    window.resize(int(height * 16 / 9), height)
    window.apply_scale(round(max(0.6, min(1.6, height / 1080.0)), 2))
    h = window.header
    h.prompt.setText("Verify: find the Teardrop view, Capture, Accept " * 2)
    for name in STEP_NAMES.values():
        h.step.setText(name)
        qtbot.wait(20)
        assert h.step.width() >= h.step.fontMetrics().horizontalAdvance(name), (name, h.step.width())
    h.side.setText("RIGHT SIDE")
    qtbot.wait(20)
    assert h.side.width() >= h.side.fontMetrics().horizontalAdvance("RIGHT SIDE")


@pytest.mark.parametrize("size", [(1920, 1080), (1280, 800)])
def test_guidance_stays_above_the_fold(qtbot, size):
    """The C-arm guidance's 'VIEW REACHED' is read while hunting: on a 1280 × 800 screen the
    step list shrinks to the current step so that it is not scrolled out of the left column."""
    from engine.procedure_events import GuidanceEvent

    w = window_at(qtbot, size)
    w.workflow_bar.update_state({}, "left", "teardrop", {"ap": 1, "inlet": 1, "teardrop": 1})
    for b in w.return_buttons.values():
        b.show()
    w.guidance.show_event(GuidanceEvent(t=0.0, side="left", view="teardrop", mode="target", status="ok", reason="",
                                        deltas=(), reached=True, joints_now=None, joints_target=None,
                                        joints_delta=None))
    qtbot.wait(50)
    visible = [k for k, lab in w.workflow_bar.step_labels.items() if lab.isVisible()]
    assert visible == (["teardrop"] if size[1] < 900 else ["ap", "inlet", "teardrop", "drill", "verify"])
    r = w.guidance.reached
    bottom = r.mapTo(w.left.viewport(), r.rect().bottomLeft()).y()
    assert bottom <= w.left.viewport().height(), (bottom, w.left.viewport().height())



def test_demo_controls_show_every_value_inside_the_dock(qtbot):
    """The dock's rows end with their values (mm, degrees): a dock narrower than its rows
    cut them off ("186 mi") behind a horizontal scroll bar."""
    from PySide6.QtWidgets import QLabel

    make_app()
    w = MainWindow(load_config(ROOT / "config" / "default.yaml"), demo=True)
    qtbot.addWidget(w)
    w.resize(1920, 1080)
    w.show()
    qtbot.wait(100)
    scroll = w.demo_dock.widget()
    assert w.demo_dock.isVisible()
    assert scroll.viewport().width() >= w.demo_controls.minimumSizeHint().width(), \
        (scroll.viewport().width(), w.demo_controls.minimumSizeHint().width())
    right = scroll.viewport().mapToGlobal(scroll.viewport().rect().topRight()).x()
    values = [lab for lab in w.demo_controls.findChildren(QLabel) if lab.text().endswith(("°", "mm"))]
    assert len(values) >= 10
    for lab in values:                                  # each value's text ends inside the dock
        end = lab.mapToGlobal(lab.rect().topLeft()).x() + lab.fontMetrics().horizontalAdvance(lab.text())
        assert lab.isVisible() and end <= right + 1, (lab.text(), end, right)


@pytest.mark.parametrize("size", [(1920, 1080), (1280, 800)])
def test_status_bar_never_cuts_research_use_only_or_the_marker_states(qtbot, size):
    """A narrow screen cuts the informative read-outs (render ms, latency, backend), never the
    research-use label, the three marker states or the registration."""
    w = window_at(qtbot, size)
    for role, lab in w.marker_labels.items():
        lab.setText(f"<span style='color:#0f0'>●</span> {role} stale")
    w.registration_label.setText("registration: from X-rays")
    w.render_label.setText("DRR cpu 904 ms (coarse 128 px)")
    w.latency_label.setText("latency 1094 ms")
    w.clock_label.setText("tracker clock +3600.000 s · jitter 1.0 ms")
    qtbot.wait(50)
    import re

    sb = w.statusBar()
    for lab in [*w.marker_labels.values(), w.registration_label, w.research_label]:
        r = lab.geometry()
        need = lab.fontMetrics().horizontalAdvance(re.sub("<[^>]+>", "", lab.text()))
        assert r.right() < sb.width() and r.width() >= need, (lab.text(), r, need, sb.width())


@pytest.mark.parametrize("size", [(1920, 1080), (1280, 800)])
def test_touch_buttons_are_as_high_as_promised(qtbot, size):
    """20 mm for a finger (or-console-ux.md: 72 px at 1080 lines); the theme's style sheet must
    not shrink them (its min-height once made them 56 px)."""
    from console.panels.workflow_bar import BUTTON_PX

    w = window_at(qtbot, size)
    qtbot.wait(50)
    scale = w.ui_scale
    bar = w.workflow_bar
    want = max(48, int(round(BUTTON_PX * scale)))
    for b in [*bar.buttons.values(), *bar.side_buttons.values()]:
        assert b.height() >= want, (b.text(), b.height(), want)
    for b in w.return_buttons.values():
        assert b.height() >= max(40, int(round(52 * scale))), (b.text(), b.height())


def test_the_status_line_does_not_say_extracting_once_the_surface_is_in(window):
    vol = ellipsoid_volume()
    window.on_ct_loaded(LoadedCT(vol, None, "test"))
    window.on_progress(0.5, "Extracting bone surface ...")
    assert window.status_text.text() == "Extracting bone surface ..." and window.progress.isVisible()
    window.on_surface(bone_surface(vol.hu, vol.affine))
    assert window.status_text.text().startswith("CT: test") and not window.progress.isVisible()
    window.status_text.setText("Capture stopped: disk full")    # a later message is not overwritten
    window.on_progress(1.0, "Extracting bone surface ...")
    window.status_text.setText("Capture stopped: disk full")
    window.on_surface(bone_surface(vol.hu, vol.affine))
    assert window.status_text.text() == "Capture stopped: disk full"


@pytest.mark.parametrize("size", [(1920, 1080), (1280, 800)])
def test_the_drill_verdict_stays_above_the_fold(qtbot, size):
    """While drilling the verdict (OK / TIGHT / BREACH) is what the surgeon reads: with 72 px
    buttons and the whole step list it was cut at the bottom of a 1080-line screen."""
    from engine.procedure_events import AssessmentEvent

    w = window_at(qtbot, size)
    w.set_focus("views")
    w.workflow_bar.update_state({}, "left", "drill", {"ap": 1, "inlet": 1, "teardrop": 2})
    for b in w.return_buttons.values():
        b.show()
    w.assessment.show()
    w.assessment.show_event(AssessmentEvent(t=0.0, side="left", kind="live", status="ok", verdict="tight",
                                            colour="amber", diameters_mm={"60": 8.1, "90": 8.1},
                                            narrowest_depth_mm={"60": 48.0, "90": 48.0},
                                            planned_diameter_mm=7.5))
    qtbot.wait(50)
    v = w.assessment.verdict
    assert v.isVisible() and v.text()
    bottom = v.mapTo(w.left.viewport(), v.rect().bottomLeft()).y()
    assert bottom <= w.left.viewport().height(), (bottom, w.left.viewport().height())
    visible = [k for k, lab in w.workflow_bar.step_labels.items() if lab.isVisible()]
    assert visible == ["drill"]                       # the header names the step; the room is the verdict's
    w.workflow_bar.update_state({}, "left", "done", {"ap": 1, "inlet": 1, "teardrop": 2, "verify": 1})
    assert not any(lab.isVisible() for lab in w.workflow_bar.step_labels.values())   # the summary's room
    w.set_focus("hunting")
    w.workflow_bar.update_state({}, "right", "teardrop", {"ap": 1, "inlet": 1})
    visible = [k for k, lab in w.workflow_bar.step_labels.items() if lab.isVisible()]
    assert visible == (["teardrop"] if size[1] < 900 else ["ap", "inlet", "teardrop", "drill", "verify"])
