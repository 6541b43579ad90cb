"""The set-up window on a running simulated OR, driven by clicks: nothing is in use until
Accept; Accept puts the pivot fit and the registration in use; closing it takes the
demo's calibration phantom off the table; an old calibration is said in the window."""

import dataclasses
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pytest
from PySide6.QtCore import Qt

from console.app import make_app
from console.dialogs.setup_wizard import SetupWizardDialog
from engine.calibration.files import CalibrationRef
from engine.ct.phantom import build_phantom
from engine.ct.source import LoadedCT
from engine.stack import build_stack
from tests.console.test_console_procedure import console_config


@pytest.fixture(scope="module")
def ct():
    vol, plans = build_phantom(2.0)
    return LoadedCT(vol, plans, "phantom 2 mm")


@pytest.fixture
def stack(tmp_path, ct):
    make_app()
    st = build_stack(console_config(tmp_path, quiet=True), tmp_path / "session", ct=ct)
    st.start()
    yield st
    st.stop()


def click(qtbot, dlg, tab, text):
    b = dlg.tab_widgets[tab].buttons[text]
    assert b.isEnabled(), f"{tab}/{text} disabled: {b.toolTip()}"
    qtbot.mouseClick(b, Qt.MouseButton.LeftButton)


def test_pivot_and_registration_by_clicks(qtbot, stack):
    dlg = SetupWizardDialog(stack)
    qtbot.addWidget(dlg)
    dlg.show()
    assert set(dlg.tab_widgets) == {"C-arm", "Cannula", "Registration"}
    assert not dlg.tab_widgets["Cannula"].buttons["Accept"].isEnabled()      # nothing to accept yet
    tip_before = stack.cfg.tool.tip_mm
    click(qtbot, dlg, "Cannula", "Collect pivot")
    qtbot.waitUntil(lambda: len(dlg.pivot._pc.pivot_poses) >= 25, timeout=20000)
    assert stack.cfg.tool.tip_mm == tip_before                              # collecting changes nothing
    click(qtbot, dlg, "Cannula", "Stop")
    qtbot.waitUntil(lambda: dlg.tab_widgets["Cannula"].buttons["Accept"].isEnabled(), timeout=3000)
    tab = dlg.tab_widgets["Cannula"]
    pivot = dlg.pivot.state().result["pivot"]
    assert "rms mm" in tab.numbers.text() and len(tab.bars.opts["height"]) == pivot["poses"] >= 20  # the poses used
    rms = pivot["rms_mm"]
    assert rms < 0.5
    fitted = dlg.pivot.state().result["pivot"]["tip_mm"]
    assert np.linalg.norm(np.subtract(fitted, (0.0, 0.0, 250.0))) < 0.5      # the simulated cannula's true tip
    assert stack.session.folder.joinpath("TOOL.yaml").exists() is False
    click(qtbot, dlg, "Cannula", "Accept")
    assert stack.cfg.tool.tip_mm == tuple(fitted)                             # in use now
    assert stack.procedure.wait_until_idle(10)
    assert "TOOL.yaml" in (stack.session.folder / "journal.jsonl").read_text()  # and journaled
    assert Path(dlg.pivot.state().accepted).name == "TOOL.yaml" and "in use" in tab.message.text().lower()
    # the registration: found in the CT, its residuals shown, accepted
    v0 = stack.registration.get().version
    click(qtbot, dlg, "Registration", "Find the frame in the CT")
    qtbot.waitUntil(lambda: dlg.registration.state().phase not in ("finding", "idle"), timeout=60000)
    qtbot.waitUntil(lambda: dlg.tab_widgets["Registration"].buttons["Accept"].isEnabled(), timeout=3000)
    assert "fre mm" in dlg.tab_widgets["Registration"].numbers.text()
    click(qtbot, dlg, "Registration", "Accept")
    assert stack.registration.get().version == v0 + 1
    # the phantom is on the table while the window is open; closing it puts the patient back
    assert stack.sim_or.true_T_S_Cali() is not None and not stack.sim_or.patient_in_beam
    dlg.done(0)
    assert stack.sim_or.true_T_S_Cali() is None and stack.sim_or.patient_in_beam
    assert not dlg._timer.isActive()


def test_an_old_calibration_is_said_in_the_window(qtbot, stack):
    old = (datetime.now(timezone.utc) - timedelta(days=90)).isoformat()
    stack.cfg = dataclasses.replace(stack.cfg, calibrations=(
        CalibrationRef("carm", "/lab/SOURCE.yaml", "0" * 64, {"date_utc": old}),))
    dlg = SetupWizardDialog(stack)
    qtbot.addWidget(dlg)
    dlg.show()
    assert dlg.warnings.isVisible() and "90 days old" in dlg.warnings.text()
    dlg.done(0)
