"""The next thing to do, and the stage's focus, for every workflow state."""

from engine.procedure_prompt import focus, prompt


def test_prompts_name_the_next_action_in_the_surgeons_words():
    assert prompt(None, None, None, False) == "Select the side: LEFT or RIGHT"
    assert prompt("left", "ap", "hunting", False) == "Find the AP view on the live DRR, then Capture"
    assert prompt("left", "ap", "hunting", False, capture_from_console=False).endswith("take the X-ray at the C-arm")
    assert prompt("right", "teardrop", "pending", False) == "Accept or Reject the Teardrop shot"
    assert prompt("left", "drill", None, False).startswith("Align the cannula")
    assert prompt("left", "drill", None, True).startswith("Drilling")
    assert prompt("left", "verify", "hunting", False, "teardrop") == "Verify: find the Teardrop view, Capture, Accept"
    assert prompt("right", "done", None, False).startswith("RIGHT side complete")
    assert prompt("right", "done", None, False, both_done=True).startswith("Both sides complete")


def test_focus_puts_the_accepted_views_large_while_drilling():
    assert [focus(s) for s in ("ap", "inlet", "teardrop", "verify", None)] == ["hunting"] * 5
    assert focus("drill") == "views" and focus("done") == "views"
