"""The planning dialog on the running console (2 mm phantom): File > Plan… opens it
non-modal with each side's plan and its two slices; a click on a slice sets the entry there;
the automatic plan fills in its clearance and diameters; a Slicer file loads from the path
field or the non-modal file dialog; the export writes lines that read back with Slicer's
conventions (engine.markups). (A console per test: ~2-4 s each on the shared 2 cores.)"""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from PySide6.QtCore import QPointF, Qt

from console.app import make_app
from console.controller import ConsoleController
from console.main_window import MainWindow
from engine.config import load_config
from engine.ct.phantom import build_phantom
from engine.ct.source import LoadedCT
from engine.markups import MARKUPS_SCHEMA, read_line
from engine.stack import build_stack

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def phantom():
    return build_phantom(2.0)


@pytest.fixture
def console(qtbot, tmp_path, phantom):
    make_app()
    cfg = load_config(ROOT / "config" / "default.yaml")
    cfg = dataclasses.replace(
        cfg, session=dataclasses.replace(cfg.session, folder=str(tmp_path / "sessions"), min_free_gb=0.0),
        xray=dataclasses.replace(cfg.xray, image_px=256), drr=dataclasses.replace(cfg.drr, preview_px=64))
    win = MainWindow(cfg)
    qtbot.addWidget(win)
    win.resize(1400, 900)
    win.show()
    vol, plans = phantom
    stack = build_stack(cfg, None, ct=LoadedCT(vol, plans, "phantom 2 mm"))
    ctl = ConsoleController(win, stack)
    stack.start()
    qtbot.waitUntil(lambda: ctl.state is not None, timeout=10000)
    yield win, stack, ctl
    ctl.detach()
    stack.stop()


def open_dialog(win, ctl, qtbot):
    menu = next(a for a in win.menuBar().actions()[0].menu().actions() if a.text() == "Plan…")
    menu.trigger()
    d = ctl.planning.dialog
    qtbot.waitUntil(lambda: d.isVisible() and "left" in d.slices and "left" in d.plans, timeout=10000)
    return d


def click_pixel(qtbot, panel, u, v):
    """A real mouse click where the panel shows pixel (u, v)."""
    scene = panel.vb.mapViewToScene(QPointF(u, v))
    pos = panel.glw.mapFromScene(scene)
    qtbot.mouseClick(panel.glw.viewport(), Qt.MouseButton.LeftButton, pos=pos)


def test_dialog_opens_non_modal_with_plans_and_slices(console, qtbot):
    win, stack, ctl = console
    d = open_dialog(win, ctl, qtbot)
    assert not d.isModal() and d.windowModality() == Qt.WindowModality.NonModal
    assert win.isEnabled()                                         # the console goes on behind it
    text = d.numbers.text()
    assert "LEFT plan" in text and "the phantom's design" in text and "clearance <b>6.6 mm" in text
    assert "lateral <b>35.0°" in text and "caudal <b>28.9°" in text and "length <b>100.0 mm" in text
    qtbot.waitUntil(lambda: "Ø max" in d.numbers.text(), timeout=10000)     # once the map is built
    for name, p in d.panels.items():
        assert p.has_image() and p.image_item.image.shape == (161, 161), name
    assert d.panels["axial-oblique"].orientation()["right"].startswith("L")
    assert d.panels["sagittal-oblique"].orientation()["bottom"].startswith("I")
    qtbot.mouseClick(d.side_buttons["right"], Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: "RIGHT plan" in d.numbers.text() and "right" in d.slices, timeout=10000)


def test_a_click_on_a_slice_sets_the_entry(console, qtbot):
    win, stack, ctl = console
    d = open_dialog(win, ctl, qtbot)
    before = stack.plans.get("left")
    known = np.add(before.entry, 60.0 * before.direction)          # where the 60 mm mark is
    u, v = d.slices["left"].slices[0].marks["60"]
    assert d.point() == "entry"
    click_pixel(qtbot, d.panels["axial-oblique"], u, v)
    qtbot.waitUntil(lambda: stack.plans.get("left").version == before.version + 1, timeout=10000)
    after = stack.plans.get("left")
    assert after.source == "picked" and np.linalg.norm(np.subtract(after.entry, known)) < 0.5
    assert np.allclose(after.target, before.target)
    qtbot.waitUntil(lambda: "picked on the slices" in d.numbers.text(), timeout=10000)
    # the target, on the other slice
    d.point_buttons["target"].setChecked(True)
    qtbot.waitUntil(lambda: d.slices["left"].plan_version == after.version, timeout=10000)
    sl = d.slices["left"].slices[1]
    click_pixel(qtbot, d.panels["sagittal-oblique"], *sl.marks["90"])
    qtbot.waitUntil(lambda: stack.plans.get("left").version == after.version + 1, timeout=10000)
    last = stack.plans.get("left")
    assert np.allclose(last.entry, after.entry)
    assert np.linalg.norm(np.subtract(last.target, np.add(after.entry, 90.0 * after.direction))) < 0.5


def test_automatic_plan_fills_in_and_exports(console, qtbot, phantom, tmp_path):
    win, stack, ctl = console
    d = open_dialog(win, ctl, qtbot)
    qtbot.mouseClick(d.auto, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: "the automatic plan" in d.numbers.text() and "Ø max" in d.numbers.text()
                    and d.auto.isEnabled(), timeout=30000)
    plan = stack.plans.get("left")
    assert plan.source == "auto" and plan.clearance_mm >= phantom[1]["left"]["clearance_mm"] - 1.0
    assert f"clearance <b>{plan.clearance_mm:.1f} mm" in d.numbers.text()
    assert d.progress.value() == 100 and "clearance" in d.status.text() and "90 mm" in d.status.text()
    # the export: lines that read back with Slicer's conventions, where the plans are
    out = tmp_path / "exported"
    d.folder.setText(str(out))
    qtbot.mouseClick(d.export, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: "files written" in d.status.text(), timeout=10000)
    for side in ("left", "right"):
        p0, p1, facts = read_line(out / f"plan_{side}.mrk.json")
        plan = stack.plans.get(side)
        assert np.allclose(p0, plan.entry) and np.allclose(p1, plan.target)
        assert facts["labels"] == ["entry", "target"] and facts["coordinate_system"] == "LPS"
    d.folder.setText("")                                           # default: the session folder
    qtbot.mouseClick(d.export, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: (stack.session.folder / "plan_left.mrk.json").is_file(), timeout=10000)


def test_load_from_the_path_field_and_the_file_dialog(console, qtbot, tmp_path):
    win, stack, ctl = console
    d = open_dialog(win, ctl, qtbot)
    f = tmp_path / "plan.mrk.json"
    f.write_text(json.dumps({"@schema": MARKUPS_SCHEMA, "markups": [{"type": "Line", "controlPoints": [
        {"label": "entry", "position": [30.0, 40.0, 34.0]}, {"label": "target", "position": [80.0, -30.0, -12.0]}]}]}))
    d.path.setText(str(f))
    qtbot.mouseClick(d.load, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: stack.plans.get("left").source == "file", timeout=10000)
    assert stack.plans.get("left").entry == (30.0, 40.0, 34.0)
    qtbot.waitUntil(lambda: "a Slicer file" in d.numbers.text(), timeout=10000)
    f.write_text("[]")                                             # a bad file: one line in the dialog
    qtbot.mouseClick(d.load, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: "not a markups document" in d.status.text(), timeout=10000)
    qtbot.mouseClick(d.side_buttons["right"], Qt.MouseButton.LeftButton)
    qtbot.mouseClick(d.browse_plan, Qt.MouseButton.LeftButton)
    fd = d.file_dialog
    assert fd.isVisible() and fd.windowModality() == Qt.WindowModality.NonModal
    f.write_text(json.dumps({"@schema": MARKUPS_SCHEMA, "markups": [{"type": "Line", "controlPoints": [
        {"label": "entry", "position": [-30.0, 40.0, 34.0]},
        {"label": "target", "position": [-80.0, -30.0, -12.0]}]}]}))
    fd.fileSelected.emit(str(f))                                   # as choosing the file does
    fd.close()
    qtbot.waitUntil(lambda: stack.plans.get("right").source == "file", timeout=10000)
    assert stack.plans.get("right").entry == (-30.0, 40.0, 34.0)
