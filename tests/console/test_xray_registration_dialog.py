"""The "Register from X-rays" dialog in the console (4 mm phantom, 128-pixel shots, a light
search): it opens from its button without blocking anything (never modal), shows the run's
progress and then, per shot, the X-ray, the DRR's edges and the checkerboard with the
similarities; Accept sets the registration; a refused result's Accept stays disabled with
the reason, and Reject keeps the registration in use."""


import numpy as np
import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QApplication

from console.app import make_app
from console.controller import ConsoleController
from console.dialogs.xray_registration import COLUMNS
from console.main_window import MainWindow
from engine.ct.phantom import view_direction, view_target
from engine.stack import build_stack
import xreg_scenes
from xreg_scenes import LIGHT, TINY, phantom4_ct


@pytest.fixture(scope="module")
def phantom4():
    return phantom4_ct()


def unregistered(cfg, tmp_path, xreg):
    return xreg_scenes.unregistered(cfg, tmp_path / "sessions", xreg)


class Console:
    """The main window on a running stack (real clock), clicked as a person would."""

    def __init__(self, qtbot, cfg, ct):
        make_app()
        self.qtbot = qtbot
        self.win = MainWindow(cfg)
        qtbot.addWidget(self.win)
        self.win.resize(1600, 1000)
        self.win.show()
        self.win.view3d.start()
        self.stack = build_stack(cfg, None, ct=ct)
        self.ctl = ConsoleController(self.win, self.stack)
        self.stack.start()
        qtbot.waitUntil(lambda: self.ctl.state is not None, timeout=5000)
        self.dialog = self.win.xray_dialog

    def close(self):
        self.dialog.hide()
        self.ctl.detach()
        self.stack.stop()
        self.win.view3d.close_vtk()

    def click(self, button):
        assert button.isEnabled(), button.toolTip()
        self.qtbot.mouseClick(button, Qt.MouseButton.LeftButton)
        assert self.stack.procedure.wait_until_idle(30)
        st = self.stack.procedure.state()
        self.qtbot.waitUntil(lambda: self.ctl.state is not None and self.ctl.state.t >= st.t, timeout=5000)

    def take_ap_and_inlet(self):
        self.click(self.win.workflow_bar.side_buttons["left"])
        for v in ("ap", "inlet"):
            self.stack.sim_or.aim_carm(view_direction(v), view_target(v))
            self.qtbot.wait(300)                   # the 200 ms pose window before the exposure
            self.click(self.win.workflow_bar.buttons["capture"])
            self.click(self.win.workflow_bar.buttons["accept"])

    def run_to_result(self):
        """Press "Register from X-rays"; the GUI keeps running while it computes."""
        self.ctl.block_meter.reset()
        self.qtbot.mouseClick(self.win.register_button, Qt.MouseButton.LeftButton)
        self.qtbot.waitUntil(lambda: self.dialog.run is not None, timeout=5000)     # running (or done already)
        assert self.dialog.isVisible() and not self.dialog.isModal()
        assert QApplication.activeModalWidget() is None
        self.qtbot.waitUntil(lambda: self.dialog.run_status not in (None, "running"), timeout=120_000)
        self.qtbot.wait(100)


@pytest.fixture
def make_console(qtbot, tmp_path, cfg, phantom4):
    made = []

    def make(xreg):
        c = Console(qtbot, unregistered(cfg, tmp_path, xreg), phantom4)
        made.append(c)
        return c
    yield make
    for c in made:
        c.close()


def test_the_dialog_shows_progress_then_the_overlays_and_accept_registers(make_console, qtbot):
    c = make_console(LIGHT)
    assert "registration: unknown" in c.win.registration_label.text()
    assert not c.win.register_button.isHidden()                # the way on while not registered
    qtbot.mouseClick(c.win.register_button, Qt.MouseButton.LeftButton)     # too early: it only opens
    assert c.dialog.isVisible() and c.dialog.run is None
    assert "accept an AP and an inlet" in c.win.register_button.toolTip()
    assert not c.dialog.buttons["accept"].isEnabled()
    c.dialog.hide()
    c.take_ap_and_inlet()
    painted = []                                                # what the GUI showed while it computed
    show = c.dialog.show_progress
    c.dialog.show_progress = lambda ev: (show(ev), painted.append(c.dialog.progress.value()))
    c.run_to_result()
    assert any(0 < v < 1000 for v in painted) and c.dialog.progress.value() == 1000
    assert c.ctl.block_meter.max_block_s < 1.0, c.ctl.block_meter.max_block_s   # never waited for it
    assert c.dialog.run_status == "done" and c.dialog.verdict.text().startswith("TRUSTED")
    assert len(c.dialog.rows) == 2
    for row in c.dialog.rows:
        for key in ("shot", "edges", "checkerboard"):
            assert row[key].image.shape[:2] == (128, 128) and not row[key].pixmap().isNull()
        assert row["edges"].image.ndim == 3 and "similarity" in row["label"].text()
    qtbot.wait(50)                                              # laid out: every picture the same size
    sizes = {(row[k].pixmap().width(), row[k].pixmap().height()) for row in c.dialog.rows
             for k in ("shot", "edges", "checkerboard")}
    assert len(sizes) == 1 and min(sizes.pop()) >= 150, sizes
    assert [c.dialog.header[k].text() for k in ("shot", "edges", "checkerboard")] == [t for _, t in COLUMNS]
    assert "similarity" in c.dialog.similarity.text()
    c.click(c.dialog.buttons["accept"])
    qtbot.waitUntil(lambda: "xray" in c.win.registration_label.text(), timeout=5000)
    assert c.stack.registration.get().method == "xray"
    assert not c.dialog.isVisible()                            # done: the window shows the registration
    assert c.win.register_button.isHidden()                    # registered: File menu / Ctrl+R only
    qtbot.waitUntil(lambda: c.ctl.frames > 0, timeout=10_000)  # the DRR preview runs now
    accepted = c.ctl.state.accepted["left"]
    assert c.ctl.shots[accepted["ap"]].T_pre_source is not None    # re-anchored: frusta in 3D


def test_a_refused_result_cannot_be_accepted_and_reject_keeps_the_registration(make_console, qtbot):
    c = make_console(TINY)
    c.take_ap_and_inlet()
    c.run_to_result()
    assert c.dialog.run_status == "done" and c.dialog.verdict.text().startswith("REFUSED")
    assert len(c.dialog.rows) == 2                              # shown all the same
    accept = c.dialog.buttons["accept"]
    assert not accept.isEnabled() and "refused" in accept.toolTip()
    assert "cannot be used" in c.dialog.reason.text()
    c.click(c.dialog.buttons["reject"])
    qtbot.waitUntil(lambda: c.dialog.run_status == "rejected", timeout=5000)
    assert not c.stack.registration.get().known and c.dialog.isVisible()
    assert c.dialog.buttons["start"].isEnabled()               # it may be run again
    assert np.isfinite(c.ctl.block_meter.max_block_s)


def test_review_pictures_of_display_size_share_the_rows_equally(qtbot):
    """384-pixel reviews (the demo's): a pixmap's size must not feed back into the layout
    (it made the first row three times the second, measured on an autopilot screenshot)."""
    from console.dialogs.xray_registration import XrayRegistrationDialog
    from engine.xray_registration_events import XrayShotReview

    grey = np.full((384, 384), 128, np.uint8)
    reviews = [XrayShotReview(f"00001{i}", v, 0.95, 0.1, grey, np.dstack([grey] * 3), grey, {"top": "S"})
               for i, v in enumerate(("ap", "inlet"))]
    d = XrayRegistrationDialog()
    qtbot.addWidget(d)
    d.show()
    d._show_reviews(reviews)
    for _ in range(3):                                          # re-laid out after each repaint
        qtbot.wait(30)
    sides = [row[k].pixmap().height() for row in d.rows for k in ("shot", "edges", "checkerboard")]
    assert max(sides) - min(sides) <= 2 and min(sides) >= 250, sides          # columns differ by rounding
