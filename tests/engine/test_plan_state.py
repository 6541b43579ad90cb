"""The plans' owner (engine/plan_state.py): where the plans start (the CT's, a resumed
session's), changes with versions and listeners, refusals that change nothing, the "plan"
journal record and its replay, and the readers (simulated OR, side check's midline, the
live assessment's deviation from the plan)."""

from types import SimpleNamespace

import numpy as np
import pytest

from engine.assessment import TrajectoryAssessment
from engine.ct.volume import Volume
from engine.plan_state import CurrentPlans, PlanError, initial_plans
from engine.procedure_assessment import plan_deviation
from engine.procedure_live import midline_x
from engine.session import Session
from engine.sim_control import SimControl, cannula_direction

PHANTOM_PLANS = {"left": {"entry": [27.7, 42.0, 35.3], "target": [78.0, -29.7, -13.0], "clearance_mm": 6.6},
                 "right": {"entry": [-27.7, 42.0, 35.3], "target": [-78.0, -29.7, -13.0], "clearance_mm": 6.6}}


def loaded(plans, phantom=True):
    vol = Volume(np.zeros((4, 4, 4), np.float32), np.eye(4), {"format": "phantom"} if phantom else {})
    return SimpleNamespace(volume=vol, plans=plans)


def test_starts_from_the_ct_and_changes_by_side_with_versions(clock):
    owner = CurrentPlans.from_loaded(loaded(PHANTOM_PLANS), clock=clock)
    left = owner.get("left")
    assert (left.source, left.version, left.clearance_mm) == ("phantom", 0, 6.6)
    assert left.entry == (27.7, 42.0, 35.3) and owner.as_dicts()["right"]["target"] == [-78.0, -29.7, -13.0]
    heard = []
    owner.subscribe(heard.append)
    clock.advance(5)
    info = owner.set("left", (30, 40, 30), (80, -30, -10), "picked", None, "mine", {"picked": "entry"})
    assert heard == [info] and info.version == 1 and info.t == clock.t and info.clearance_mm is None
    assert owner.get("right").version == 0                        # the other side is untouched
    assert owner.set("left", (31, 40, 30), (80, -30, -10), "auto", 7.0).version == 2
    assert owner.as_dicts()["left"] == {"entry": [31.0, 40.0, 30.0], "target": [80.0, -30.0, -10.0],
                                        "clearance_mm": 7.0}
    assert owner.get("left").length_mm == pytest.approx(np.linalg.norm([49, -70, -40]))


@pytest.mark.parametrize("args, reason", [
    (("middle", (0, 0, 0), (0, -100, 0), "file"), "side must be"),
    (("left", (0, 0), (0, -100, 0), "file"), "entry must be 3 finite"),
    (("left", (0, 0, 0), (0, np.nan, 0), "file"), "target must be 3 finite"),
    (("left", (0, 0, 0), (0, 0.5, 0), "file"), "less than 1 mm apart"),
    (("left", (0, 0, 0), (0, -100, 0), "guess"), "source must be"),
])
def test_a_bad_plan_is_refused_and_nothing_changes(args, reason):
    owner = CurrentPlans.from_loaded(loaded(PHANTOM_PLANS))
    heard = []
    owner.subscribe(heard.append)
    with pytest.raises(PlanError, match=reason):
        owner.set(*args)
    assert heard == [] and owner.get("left").version == 0


def test_a_bad_sidecar_plan_is_a_problem_not_a_crash():
    plans, problems = initial_plans(loaded({"left": {"entry": [1, 2]}, "right": PHANTOM_PLANS["right"]},
                                           phantom=False))
    assert set(plans) == {"right"} and plans["right"].source == "ct"
    assert len(problems) == 1 and "left plan is not usable" in problems[0]
    assert initial_plans(None) == ({}, [])


def test_journaled_and_restored_on_resume(tmp_path, cfg, clock):
    folder = tmp_path / "s"
    s = Session.create(folder, cfg, clock=clock, disk_usage=lambda p: SimpleNamespace(free=10 ** 12))
    owner = CurrentPlans.from_loaded(loaded(PHANTOM_PLANS), s)
    info = owner.set("left", (30, 40, 30), (80, -30, -10), "auto", 8.37, "S2AI left (automatic)",
                     {"evaluations": 693})
    s.note_plan(info.record())
    s.note_plan(owner.set("left", (32, 40, 30), (80, -30, -10), "picked").record())     # the last one counts
    s.close()
    back = Session.open(folder, readonly=True)
    assert back.plans["left"]["source"] == "picked" and back.plans["left"]["entry"] == [32, 40, 30]
    assert "right" not in back.plans and not back.problems
    resumed = CurrentPlans.from_loaded(loaded(PHANTOM_PLANS), back)
    left = resumed.get("left")
    assert (left.source, left.entry, left.version) == ("picked", (32.0, 40.0, 30.0), 0)
    assert left.details["resumed"] is True
    assert resumed.get("right").source == "phantom"               # never changed: still the CT's
    with Session.open(folder, cfg, disk_usage=lambda p: SimpleNamespace(free=10 ** 12)) as again:
        with pytest.raises(ValueError, match="side"):
            again.note_plan({"side": "middle", "entry": [0, 0, 0], "target": [1, 1, 1]})


def test_the_readers_follow_the_owner():
    owner = CurrentPlans.from_loaded(loaded(PHANTOM_PLANS))
    ct = loaded(PHANTOM_PLANS)
    assert midline_x(ct, owner.as_dicts()) == pytest.approx(0.0)
    owner.set("right", (-21.7, 42.0, 35.3), (-78.0, -29.7, -13.0), "picked")
    assert midline_x(ct, owner.as_dicts()) == pytest.approx((27.7 - 21.7) / 2)     # between the entries

    class FakeOR:
        def set_tool_pose(self, tip, direction, frame):
            self.pose = (np.asarray(tip), np.asarray(direction), frame)
    sim = FakeOR()
    ctl = SimControl(sim, owner)
    assert ctl.place_cannula("right", 30.0, 20.0, depth=10.0).ok
    d = cannula_direction("right", 30.0, 20.0)
    assert np.allclose(sim.pose[0], np.array([-21.7, 42.0, 35.3]) + 10 * d) and sim.pose[2] == "pre"


def test_deviation_from_the_plan():
    owner = CurrentPlans.from_loaded(loaded({}))
    plan = owner.set("left", (0, 0, 0), (0, -100, 0), "script")
    tilted = (np.sin(np.radians(5)), -np.cos(np.radians(5)), 0.0)     # 5 deg off, entry 3-4-0 away
    a = TrajectoryAssessment((3.0, 4.0, 0.0), tilted, ())
    dev = plan_deviation(plan, a)
    assert dev["plan_angle_deg"] == pytest.approx(5.0) and dev["plan_entry_mm"] == pytest.approx(5.0)
    assert plan_deviation(None, a) == {}
