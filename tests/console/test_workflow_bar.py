"""The workflow bar enables exactly what the engine allows and forwards clicks and keys."""

from PySide6.QtCore import Qt

from console.app import make_app
from console.panels.workflow_bar import ACTIONS, WorkflowBar


def test_buttons_follow_allowed_actions_and_keys_respect_them(qtbot):
    make_app()
    bar = WorkflowBar()
    qtbot.addWidget(bar)
    bar.show()
    bar.activateWindow()
    qtbot.waitUntil(bar.isActiveWindow, timeout=3000)   # window shortcuts need the active window
    fired = []
    bar.action.connect(fired.append)
    allowed = {name: (False, "no pending shot") for name in ACTIONS}
    allowed["capture"] = (True, "")
    bar.update_state(allowed, "left", "inlet", {"ap": 2, "inlet": 1})
    assert [n for n, b in bar.buttons.items() if b.isEnabled()] == ["capture"]
    assert bar.buttons["accept"].toolTip() == "no pending shot"
    assert bar.side_buttons["left"].isChecked() and not bar.side_buttons["right"].isChecked()
    assert bar.step_labels["inlet"].property("current") is True
    assert "2 shots" in bar.step_labels["ap"].text() and "1 shot" in bar.step_labels["inlet"].text()
    assert "[C]" in bar.buttons["capture"].text()          # the key is shown on the button
    assert not bar.reason.isVisible()                        # no room taken until there is a reason
    qtbot.keyClick(bar, Qt.Key.Key_A)                        # accept: refused, reason shown
    assert fired == [] and "no pending shot" in bar.reason.text() and bar.reason.isVisible()
    qtbot.keyClick(bar, Qt.Key.Key_C)
    assert fired == ["capture"]
    qtbot.mouseClick(bar.buttons["capture"], Qt.MouseButton.LeftButton)
    assert fired == ["capture", "capture"]


def test_each_key_on_a_button_is_the_one_that_fires_it_and_no_two_buttons_show_the_same(qtbot):
    """"RIGHT [R]" beside "Reject [R]" would send a tired hand's R to the wrong button."""
    make_app()
    bar = WorkflowBar()
    qtbot.addWidget(bar)
    bar.show()
    bar.activateWindow()
    qtbot.waitUntil(bar.isActiveWindow, timeout=3000)
    buttons = list(bar.buttons.values()) + list(bar.side_buttons.values())
    shown = [b.text().rsplit("[", 1)[1].rstrip("]") for b in buttons]
    assert len(set(shown)) == len(shown), shown
    assert bar.side_buttons["right"].text().endswith("[\u21e7R]")
    sides, fired = [], []
    bar.side_selected.connect(sides.append)
    bar.action.connect(fired.append)
    allowed = {name: (True, "") for name in ACTIONS}
    bar.update_state(allowed, "left", "ap", {})
    qtbot.keyClick(bar, Qt.Key.Key_R, Qt.KeyboardModifier.ShiftModifier)   # ⇧R: the right side
    assert sides == ["right"] and fired == []
    qtbot.keyClick(bar, Qt.Key.Key_R)                                      # R alone: reject
    assert fired == ["reject"] and sides == ["right"]
