"""The guidance read-out's paint pacing: at most GUIDE_HZ repaints of the numbers, always
ending on the latest event; a change of kind ("view reached", a new view) at once; nothing
painted after it was cleared."""

import time

import pytest

from console.app import make_app
from console.panels.guide_panels import GUIDE_HZ, GuidancePanel
from engine.procedure_events import GuidanceEvent, JointDelta


def event(orbital_deg: float, reached=False, view="ap", mode="target"):
    d = (JointDelta("orbital", "Orbital", orbital_deg, "deg", 1.0, reached, "toward the head"),)
    return GuidanceEvent(t=0.0, side="left", view=view, mode=mode, status="ok", reason="", deltas=d,
                         reached=reached, joints_now=None, joints_target=None, joints_delta=None)


def shown_value(panel) -> str:
    return panel.rows["orbital"][1].text()


@pytest.fixture
def panel(qtbot):
    make_app()
    p = GuidancePanel()
    qtbot.addWidget(p)
    return p


def test_numbers_repaint_at_most_guide_hz_and_end_on_the_latest(panel, qtbot):
    panel.show_event(event(10.0))
    assert "+10.0°" in shown_value(panel) and panel.isVisible()          # the first paints at once
    t0 = time.monotonic()
    for k in range(1, 30):                                             # tracker rate: 30 in a burst
        panel.show_event(event(10.0 - 0.1 * k))
    if time.monotonic() - t0 < 0.5 / GUIDE_HZ:                          # (a slow machine may be past it)
        assert "+10.0°" in shown_value(panel)                          # held: not 30 repaints
    qtbot.waitUntil(lambda: "+7.1°" in shown_value(panel), timeout=int(3000 / GUIDE_HZ))   # the last one


def test_view_reached_and_a_new_view_paint_at_once(panel):
    panel.show_event(event(2.0))
    panel.show_event(event(0.4, reached=True))                          # within the interval
    assert panel.reached.text() == "VIEW REACHED" and "✓" in shown_value(panel)
    panel.show_event(event(5.0, reached=False))                         # lost again: at once too
    assert panel.reached.text() == "" and "+5.0°" in shown_value(panel)
    panel.show_event(event(-20.0, view="inlet"))
    assert panel.title.text() == "C-ARM TO INLET" and "-20.0°" in shown_value(panel)


def test_nothing_is_painted_after_clear(panel, qtbot):
    panel.show_event(event(3.0))
    t0 = time.monotonic()
    panel.show_event(event(2.0))                                        # waits for the interval
    held = time.monotonic() - t0 < 0.5 / GUIDE_HZ                       # (a pre-empted test may be past it)
    panel.clear()
    qtbot.wait(int(2500 / GUIDE_HZ))
    assert not panel.isVisible()
    if held:
        assert "+3.0°" in shown_value(panel)                            # the held one was never painted
    panel.show_event(event(1.5))                                        # after a clear: at once
    assert panel.isVisible() and "+1.5°" in shown_value(panel)
