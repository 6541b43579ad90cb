"""The whole console on the simulated OR, driven by clicks: the workflow bar follows the
engine's state machine, rejected shots go back to hunting, the drawn trajectory passes
through an independently rendered bead, the 3D view shows frusta, stale markers show."""

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest
from PySide6.QtCore import Qt

from console.app import make_app
from console.controller import ConsoleController
from console.main_window import MainWindow
from engine.config import load_config
from engine.ct.phantom import build_phantom, view_direction, view_target
from engine.ct.source import LoadedCT
from engine.ct.volume import Volume
from engine.stack import build_stack
from tests.running_console import running_console

ROOT = Path(__file__).resolve().parents[2]
BEAD_S_MM = 70.0            # the bead sits 70 mm ahead of the cannula tip, on its axis


@pytest.fixture(scope="module")
def phantom():
    vol, plans = build_phantom(2.0)
    return vol, plans


def console_config(tmp_path, quiet=False):
    cfg = load_config(ROOT / "config" / "default.yaml")
    sim = dataclasses.replace(cfg.tracking.sim, noise_mm=0.0, noise_deg=0.0) if quiet else cfg.tracking.sim
    return dataclasses.replace(
        cfg, session=dataclasses.replace(cfg.session, folder=str(tmp_path / "sessions"), min_free_gb=0.0),
        xray=dataclasses.replace(cfg.xray, image_px=384, calibration_error_mm=0.0 if quiet else 1.7,
                                 photons_per_pixel=1e7 if quiet else cfg.xray.photons_per_pixel),
        tracking=dataclasses.replace(cfg.tracking, sim=sim),
        drr=dataclasses.replace(cfg.drr, preview_px=128))


class Console:
    def __init__(self, qtbot, cfg, ct, session_folder=None, resume=False, bone=False):
        make_app()
        self.qtbot = qtbot
        self.win = MainWindow(cfg)
        qtbot.addWidget(self.win)
        self.win.resize(1700, 1000)
        self.win.show()
        self.win.view3d.start()
        if bone:                                   # as ConsoleApp does: the surface, then the stack
            from console.vtk_util import bone_surface

            self.win.on_ct_loaded(ct)
            self.win.on_surface(bone_surface(ct.volume.hu, ct.volume.affine))
        self.stack = build_stack(cfg, session_folder, ct=ct, resume=resume)
        self.ctl = ConsoleController(self.win, self.stack)
        self.stack.start()
        qtbot.waitUntil(lambda: self.ctl.state is not None, timeout=5000)

    def close(self):
        self.ctl.detach()
        self.stack.stop()
        self.win.view3d.close_vtk()

    def click(self, name):
        b = self.win.workflow_bar.buttons[name]
        assert b.isEnabled(), f"{name} disabled: {b.toolTip()}"
        n = self.ctl.bridge.delivered
        self.qtbot.mouseClick(b, Qt.MouseButton.LeftButton)
        self.settle(n)

    def settle(self, n=None):
        """Wait until the procedure handled everything and the GUI received its state."""
        assert self.stack.procedure.wait_until_idle(60)
        st = self.stack.procedure.state()
        self.qtbot.waitUntil(lambda: self.ctl.state is not None and self.ctl.state.t >= st.t, timeout=5000)

    def select_side(self, side):
        """Click the side's button, as a person does, and wait for its state."""
        self.qtbot.mouseClick(self.win.workflow_bar.side_buttons[side], Qt.MouseButton.LeftButton)
        self.settle()

    def answer(self, answer):
        """Click one of the confirm bar's answers (the question must be showing)."""
        bar = self.win.confirm_bar
        assert bar.isVisible() and answer in bar.buttons, (bar.text.text(), list(bar.buttons))
        self.qtbot.mouseClick(bar.buttons[answer], Qt.MouseButton.LeftButton)
        self.settle()

    def aim(self, view, side):
        self.stack.sim_or.aim_carm(view_direction(view, side), view_target(view, side))
        self.qtbot.wait(300)

    def enabled(self):
        return {n for n, b in self.win.workflow_bar.buttons.items() if b.isEnabled()}


@pytest.fixture
def console(qtbot, tmp_path, phantom):
    vol, plans = phantom
    c = Console(qtbot, console_config(tmp_path), LoadedCT(vol, plans, "phantom 2 mm"))
    yield c
    c.close()


def bar_matches_engine(c: Console):
    st = c.ctl.state
    engine_ok = {n for n in c.win.workflow_bar.buttons if st.allowed.get(n, (False, ""))[0]}
    assert c.enabled() == engine_ok
    cur = [k for k, lab in c.win.workflow_bar.step_labels.items() if lab.property("current")]
    assert cur == [st.step]
    for k, lab in c.win.workflow_bar.step_labels.items():
        if k != "drill":
            assert f"{st.step_counts.get(k, 0)} shot" in lab.text()


def test_a_whole_side_by_clicks(console, qtbot):
    c = console
    c.select_side("left")
    assert c.ctl.state.side == "left" and c.ctl.state.step == "ap"
    assert c.enabled() == {"capture"}                        # nothing to accept yet
    bar_matches_engine(c)
    for view in ("ap", "inlet", "teardrop"):
        c.aim(view, "left")
        c.click("capture")
        assert c.ctl.state.view_state == "pending"
        assert {"accept", "reject"} <= c.enabled()
        bar_matches_engine(c)
        c.click("accept")
        bar_matches_engine(c)
        assert c.win.shot_panels[view].has_image()
    assert c.ctl.state.step == "drill"
    c.qtbot.wait(1200)                                         # past the histogram's deferral
    for view in ("ap", "inlet", "teardrop"):                   # every accepted shot in its full window
        assert tuple(float(v) for v in c.win.shot_panels[view].image_item.levels) == (0.0, 255.0), view
    assert "start_drilling" in c.enabled() and "drilling_done" not in c.enabled()
    c.click("start_drilling")
    assert "drilling_done" in c.enabled() and "start_drilling" not in c.enabled()
    c.click("drilling_done")
    bar_matches_engine(c)
    c.click("capture")                                         # verification shot
    c.click("accept")
    bar_matches_engine(c)
    counts = dict(c.ctl.state.step_counts)
    assert counts["ap"] == 1 and counts["inlet"] == 1 and counts["teardrop"] == 1
    # the 3D view has a frustum per accepted view and is not blank
    assert {"shot:ap", "shot:inlet", "shot:teardrop"} <= set(c.win.view3d.item_keys())
    px = c.win.view3d.pixels()
    assert px.reshape(-1, 3).std(0).max() > 10
    assert c.win.shot_panels["teardrop"].title.text() == "ACCEPTED TEARDROP · LEFT"
    # the right side: the shared AP and inlet are shown for it, and never labelled LEFT there
    c.select_side("right")
    assert c.ctl.state.side == "right" and not c.win.confirm_bar.isVisible()
    for view in ("ap", "inlet"):
        assert c.win.shot_panels[view].title.text() == f"ACCEPTED {view.upper()} · BOTH SIDES"
    assert not c.win.shot_panels["teardrop"].has_image()


def test_rejected_shot_returns_to_hunting_and_is_counted(console, qtbot):
    c = console
    c.select_side("right")
    c.aim("ap", "right")
    c.click("capture")
    c.click("reject")
    st = c.ctl.state
    assert st.step == "ap" and st.view_state == "hunting" and st.step_counts["ap"] == 1
    assert "accept" not in c.enabled() and not c.win.shot_panels["ap"].has_image()
    # no shot beside the preview now: the target view's DRR (or nothing), never the rejected X-ray
    assert c.ctl.pending_shown is None
    assert not c.win.pending_panel.has_image() or c.win.pending_panel.title.text().startswith("TARGET")
    bar_matches_engine(c)


def test_stale_marker_shows_the_banner_and_freezes_the_preview(console, qtbot):
    c = console
    qtbot.waitUntil(lambda: c.ctl.frames > 0, timeout=20000)
    c.stack.sim_or.set_visible(c.stack.cfg.markers.carm, False)
    qtbot.waitUntil(lambda: c.win.drr_panel.banner.isVisible(), timeout=5000)
    assert "frozen" in c.win.drr_panel.banner.text().lower()
    frames = c.ctl.frames
    qtbot.wait(500)
    assert c.ctl.frames == frames                     # no new frame while the C-arm is lost
    qtbot.waitUntil(lambda: "lost" in c.win.marker_labels["carm"].text()
                    or "stale" in c.win.marker_labels["carm"].text(), timeout=3000)
    c.stack.sim_or.set_visible(c.stack.cfg.markers.carm, True)
    qtbot.waitUntil(lambda: not c.win.drr_panel.banner.isVisible(), timeout=5000)


def test_a_lost_cannula_leaves_the_3d_view_and_comes_back(console, qtbot):
    """The 2D overlays hide an untracked cannula; the 3D view must not keep it at its last pose."""
    c = console
    v = c.win.view3d
    qtbot.waitUntil(v.cannula_shown, timeout=10000)
    c.stack.sim_or.set_visible(c.stack.cfg.markers.tool, False)
    qtbot.waitUntil(lambda: not v.cannula_shown(), timeout=5000)
    assert not v.call(lambda ren: any(a.GetVisibility() for a in v.cannula.actors))
    c.stack.sim_or.set_visible(c.stack.cfg.markers.tool, True)
    qtbot.waitUntil(v.cannula_shown, timeout=5000)


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="per-thread nice is Linux's")
def test_the_console_s_3d_renderer_runs_below_the_gui_thread(qtbot, tmp_path, phantom):
    """ConsoleApp sets the background level before the 3D view's thread starts (started
    first, it ran level with the GUI thread, and so did llvmpipe's threads)."""
    import threading

    from engine import thread_priority as tp

    vol, plans = phantom
    cfg = console_config(tmp_path)
    assert cfg.threads.background_nice > 0
    try:
        with running_console(qtbot, cfg, tmp_path / "s", LoadedCT(vol, plans, "phantom 2 mm")) as capp:
            tid = capp.win.view3d.call(lambda ren: threading.get_native_id())
            assert tp.thread_nice(tid) == min(19, tp.thread_nice() + cfg.threads.background_nice)
    finally:
        tp.configure(0)


def bead_volume(vol: Volume, centre_lps, radius_mm=3.0, hu=30000.0) -> Volume:
    """The phantom with a metal bead (a sphere) centred on a voxel centre near ``centre_lps``."""
    ijk = np.round(vol.lps_to_index(centre_lps)).astype(int)
    centre = vol.index_to_lps(ijk)
    hu_arr = np.array(vol.hu, dtype=np.float32)
    r = int(np.ceil(radius_mm / vol.spacing.min())) + 1
    sl = tuple(slice(c - r, c + r + 1) for c in ijk)
    g = np.stack(np.meshgrid(*[np.arange(s.start, s.stop) for s in sl], indexing="ij"), -1)
    d = np.linalg.norm(vol.index_to_lps(g.reshape(-1, 3)) - centre, axis=1).reshape(g.shape[:3])
    block = hu_arr[sl]
    block[d <= radius_mm] = hu
    return Volume(hu_arr, vol.affine), centre


def screen_array(widget):
    from PySide6.QtGui import QImage

    q = widget.grab().toImage().convertToFormat(QImage.Format.Format_RGB888)
    w, h = q.width(), q.height()
    buf = np.frombuffer(q.constBits(), np.uint8, count=q.bytesPerLine() * h).reshape(h, q.bytesPerLine())
    return buf[:, :3 * w].reshape(h, w, 3).astype(int)


def test_drawn_trajectory_passes_through_an_x_rayed_bead_on_the_cannula_axis(qtbot, tmp_path, phantom):
    """Independent check: the bead's image comes from the simulated X-ray (DRR of the CT),
    the line from the tracked cannula through the kinematic chain; they must agree."""
    vol, plans = phantom
    plan = plans["left"]
    e, t = np.asarray(plan["entry"]), np.asarray(plan["target"])
    d = (t - e) / np.linalg.norm(t - e)
    tip = e - 10.0 * d
    bead_vol, bead = bead_volume(vol, tip + BEAD_S_MM * d)
    tip = bead - BEAD_S_MM * d                        # the axis passes exactly through the bead
    c = Console(qtbot, console_config(tmp_path, quiet=True), LoadedCT(bead_vol, plans, "bead"))
    try:
        c.select_side("left")                  # (the demo cannula moves to the side chosen)
        c.stack.sim_or.set_tool_pose(tip, d, frame="pre")
        c.aim("ap", "left")
        c.click("capture")
        c.click("accept")
        panel = c.win.shot_panels["ap"]
        qtbot.waitUntil(panel.overlay_visible, timeout=5000)
        qtbot.wait(200)
        with_line = screen_array(panel.glw)
        # the bead, from the X-ray alone: the metal's extreme attenuation in the raw shot
        shot = c.ctl.shots[c.ctl.shown["ap"]]
        from scipy.ndimage import median_filter

        raw = np.asarray(shot.image, dtype=np.float64)
        bump = raw - median_filter(raw, size=41)        # a compact blob on a smooth background
        h, w_ = raw.shape
        yy, xx = np.mgrid[:h, :w_]
        bump[np.hypot(xx - (w_ - 1) / 2, yy - (h - 1) / 2) > 0.5 * min(h, w_) - 25] = 0   # FOV edge
        from scipy.ndimage import label

        # the shot also shows the K-wire (a steel line behind the tip): the bead is the
        # compact blob among the metal
        lab, n = label(bump > 0.3 * bump.max())
        blobs = []
        for i in range(1, n + 1):
            vs, us = np.nonzero(lab == i)
            extent = max(np.ptp(us), np.ptp(vs)) + 1
            blobs.append((len(us) / extent ** 2, i))       # 0.79 for a disc, small for a line
        metal = lab == max(blobs)[1]
        vs, us = np.nonzero(metal)
        assert 20 <= len(us) < 400 and max(blobs)[0] > 0.5, (len(us), max(blobs))   # ~13 px across at 384 px
        w = bump[metal]
        bead_uv = np.array([(us * w).sum() / w.sum(), (vs * w).sum() / w.sum()])
        from PySide6.QtCore import QPointF
        from engine.imagetransform import apply_to_points
        disp_uv = apply_to_points([bead_uv], c.stack.cfg.display, raw.shape)[0]
        pt = panel.glw.mapFromScene(panel.vb.mapViewToScene(QPointF(*disp_uv)))
        bead_px = np.array([pt.x(), pt.y()])
        # the drawn trajectory: the overlay's cyan pixels in the grabbed panel
        cyan = (with_line[..., 0] < 80) & (with_line[..., 1] > 170) & (with_line[..., 2] > 190)
        ly, lx = np.nonzero(cyan)
        assert len(lx) > 20
        # fit the line through the cyan pixels near the bead and measure the bead's distance
        near = np.hypot(lx - bead_px[0], ly - bead_px[1]) < 40
        assert near.sum() > 10
        P = np.column_stack([lx[near], ly[near]]).astype(float)
        m = P.mean(0)
        u = np.linalg.svd(P - m)[2][0]
        off = bead_px - m
        dist = abs(off[0] * u[1] - off[1] * u[0])
        assert dist <= 1.0, f"bead {bead_px} is {dist:.2f} screen px from the drawn trajectory"
    finally:
        c.close()


def test_cannula_on_the_other_side_warns_and_capture_asks_without_a_modal_dialog(console, qtbot):
    c = console
    plans = c.stack.ct.plans
    c.select_side("left")
    e = np.asarray(plans["right"]["entry"])
    c.stack.sim_or.set_tool_pose(e + [0, 30, 0], [0, -1.0, 0], frame="pre")   # over the RIGHT entry
    qtbot.waitUntil(lambda: c.win.side_warning.isVisible(), timeout=5000)
    assert "RIGHT" in c.win.side_warning.text() and "LEFT side is selected" in c.win.side_warning.text()
    c.click("capture")                                  # the question shows in the window; nothing blocks
    assert c.ctl.state.confirm is not None and c.ctl.state.confirm.kind == "side_mismatch"
    assert c.win.confirm_bar.isVisible() and "Take the X-ray anyway" in c.win.confirm_bar.text.text()
    c.answer("cancel")                                  # the operator says no: no exposure
    assert c.ctl.state.step_counts.get("ap", 0) == 0 and not c.win.confirm_bar.isVisible()
    c.click("capture")
    c.answer("capture")                                 # yes: the X-ray is taken, and counted
    assert c.ctl.state.step_counts["ap"] == 1 and c.ctl.state.view_state == "pending"
    c.click("reject")
    c.stack.sim_or.set_tool_pose(np.asarray(plans["left"]["entry"]) + [0, 30, 0], [0, -1.0, 0], frame="pre")
    qtbot.waitUntil(lambda: not c.win.side_warning.isVisible(), timeout=5000)
    c.click("capture")                                  # now no question is asked
    assert c.ctl.state.step_counts["ap"] == 2 and c.ctl.state.confirm is None


def test_capture_before_a_side_is_chosen_asks_for_the_side(console, qtbot):
    c = console
    assert c.ctl.state.side is None
    c.click("capture")
    q = c.ctl.state.confirm
    assert q is not None and q.kind == "choose_side" and {"left", "right", "none"} <= set(c.win.confirm_bar.buttons)
    assert len(c.stack.session.shots_on_disk) == 0      # nothing exposed before the answer
    c.answer("right")
    st = c.ctl.state
    assert st.side == "right" and st.step_counts["ap"] == 1 and st.view_state == "pending"
    assert c.ctl.shots[st.pending].side == "right"


def test_unregistered_ct_shows_the_banner_hides_the_bone_until_registered(qtbot, tmp_path, phantom):
    from engine.config import Registration
    from engine.geometry import RigidTransform

    vol, plans = phantom
    cfg = dataclasses.replace(console_config(tmp_path), registration=Registration(state="unknown"))
    c = Console(qtbot, cfg, LoadedCT(vol, plans, "phantom 2 mm"), bone=True)
    try:
        qtbot.waitUntil(lambda: "not registered" in c.win.banner.text(), timeout=5000)
        assert c.win.banner.isVisible() and not c.win.view3d.bone_visible()
        qtbot.waitUntil(lambda: "not registered" in c.win.drr_panel.banner.text(), timeout=5000)
        assert c.ctl.frames == 0
        # a registration made while running (a wizard, register-xray): preview and bone come
        T = RigidTransform(np.asarray(load_config(ROOT / "config" / "default.yaml").registration.T_P_Pre.matrix))
        c.stack.registration.set(T, "markers", {"fre_mm": 0.3})
        qtbot.waitUntil(lambda: c.ctl.frames > 0, timeout=20000)
        assert c.win.view3d.bone_visible() and not c.win.banner.isVisible()
        assert "markers" in c.win.registration_label.text()
        assert c.stack.session.registrations[-1]["method"] == "markers"      # journaled
    finally:
        c.close()


def test_resumed_session_shows_its_accepted_shots_again(qtbot, tmp_path, phantom):
    vol, plans = phantom
    cfg = console_config(tmp_path)
    ct = LoadedCT(vol, plans, "phantom 2 mm")
    c = Console(qtbot, cfg, ct, session_folder=tmp_path / "s1")
    try:
        c.select_side("left")
        c.aim("ap", "left")
        c.click("capture")
        rejected = c.ctl.state.pending
        c.click("reject")
        assert rejected in c.stack.procedure.shots              # still the side's latest shot
        c.click("capture")
        # no longer: its images are let go of in the engine and the console (on disk only)
        qtbot.waitUntil(lambda: rejected not in c.ctl.shots, timeout=5000)
        assert rejected not in c.stack.procedure.shots
        c.click("capture")                      # supersedes the pending one
        superseded = [sid for sid in c.stack.session.workflow.shots if sid != rejected][0]
        c.click("accept")
        c.click("capture")                      # an inlet shot left pending when the console quits
        in_use = {c.ctl.state.accepted["left"]["ap"], c.ctl.state.pending}
        qtbot.waitUntil(lambda: set(c.ctl.shots) == in_use, timeout=5000)
        assert set(c.stack.procedure.shots) == in_use and superseded not in in_use
    finally:
        c.close()
    on_disk = sorted(p.name for p in (tmp_path / "s1" / "shots").iterdir())
    assert len(on_disk) == 4 and rejected in on_disk and superseded in on_disk       # nothing lost
    c = Console(qtbot, cfg, ct, session_folder=tmp_path / "s1", resume=True)
    try:
        c.settle()
        st = c.ctl.state
        assert st.side == "left" and st.step == "inlet" and st.view_state == "pending"
        assert dict(st.step_counts)["ap"] == 3 and dict(st.step_counts)["inlet"] == 1
        assert set(c.stack.procedure.shots) == in_use            # only what is shown is read back
        qtbot.waitUntil(lambda: c.win.shot_panels["ap"].has_image(), timeout=5000)
        assert c.win.pending_panel.has_image()
        assert "shot:ap" in c.win.view3d.item_keys()
        c.click("accept")                         # the resumed pending shot can be decided
        assert c.ctl.state.step == "teardrop"
    finally:
        c.close()


def test_a_restarted_stack_has_one_controller_on_the_buttons(qtbot, tmp_path, phantom):
    """reconfigure (a calibration accepted) restarts the stack on the same session: the old
    controller must let go of the window's buttons, or a click would act twice."""
    vol, plans = phantom
    cfg = console_config(tmp_path)
    with running_console(qtbot, cfg, tmp_path / "s", LoadedCT(vol, plans, "phantom 2 mm")) as capp:
        first = capp.stack
        capp.reconfigure(cfg)
        assert capp.stack is not first and capp.stack.session.folder == tmp_path / "s"
        qtbot.mouseClick(capp.win.workflow_bar.side_buttons["left"], Qt.MouseButton.LeftButton)
        assert capp.stack.procedure.wait_until_idle(10)
        qtbot.waitUntil(lambda: capp.controller.state is not None and capp.controller.state.side == "left",
                        timeout=5000)
        journal = (tmp_path / "s" / "journal.jsonl").read_text().splitlines()
        actions = [line for line in journal if '"select_side"' in line]
        assert len(actions) == 1 and any('"resumed"' in line for line in journal)


def test_overlays_repaint_at_most_overlay_hz_and_end_on_the_latest(console, qtbot):
    """OverlayEvents come at tracker rate; the shots' trajectory is repainted at most
    OVERLAY_HZ times a second, always ending on the latest event."""
    from console import controller as cc
    from engine.augmentation import TrajectoryOverlay
    from engine.procedure_events import OverlayEvent

    c = console
    c.select_side("left")
    c.aim("ap", "left")
    c.click("capture")
    c.click("accept")
    sid = c.ctl.state.accepted["left"]["ap"]
    for u in c.ctl._unsub:                       # only the events this test sends from now on
        u()
    c.ctl._unsub = []

    def ev(x):
        axis = np.column_stack([np.linspace(x, x + 50, 10), np.full(10, 100.0)])
        ov = TrajectoryOverlay(tip=axis[0], axis=axis, axis_s=np.linspace(0, 50, 10), ticks_s=np.array([10.0]),
                               ticks_uv=axis[2:3], ticks_normal=np.array([[0.0, 1.0]]), screw_ends={}, visible=True)
        return OverlayEvent(t=0.0, overlays={sid: ov}, hidden={}, tool_state="ok")

    def drawn_x():
        return float(c.win.shot_panels["ap"].overlay_axis()[0, 0])

    qtbot.wait(300)                               # what was posted before is delivered and painted
    qtbot.wait(int(3000 / cc.OVERLAY_HZ))         # and the last paint is older than the interval
    c.ctl.on_overlays(ev(10.0))
    t0 = time.perf_counter()
    assert drawn_x() == 10.0                      # the first: at once
    for x in (20.0, 30.0, 40.0):                  # within the interval: held ...
        c.ctl.on_overlays(ev(x))
    if time.perf_counter() - t0 < 0.5 / cc.OVERLAY_HZ:       # (a pre-empted test may be past it)
        assert drawn_x() == 10.0
    qtbot.waitUntil(lambda: drawn_x() == 40.0, timeout=int(3000 / cc.OVERLAY_HZ))   # ... then the latest
