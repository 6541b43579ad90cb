"""The autopilot's view criteria and alignment rule, on poses with known answers: exactly on
the view passes, a few degrees or millimetres off fails (engine/autopilot/criteria.py,
engine/autopilot/alignment.py)."""

from types import SimpleNamespace

import numpy as np
import pytest

from engine.autopilot import alignment as al
from engine.autopilot import criteria as cr
from engine.config import CArmModel
from engine.ct.phantom import INLET_TILT_DEG, build_phantom, ground_truth_plans, view_direction, view_target
from engine.geometry import RigidTransform, rotation_about
from engine.kinematics import Tool

K = np.array([[1000.0, 0.0, 63.5], [0.0, 1000.0, 63.5], [0.0, 0.0, 1.0]])
PLAN = ground_truth_plans()["left"]
L, P, S = np.eye(3)


def source_pose(d, through, iso_mm=600.0) -> RigidTransform:
    """A source looking along ``d`` through ``through`` (iso distance ahead), image x toward
    patient left as the C-arm shows it (CT LPS mm)."""
    z = np.asarray(d, float) / np.linalg.norm(d)
    x = L - (L @ z) * z
    if np.linalg.norm(x) < 1e-6:
        x = P - (P @ z) * z
    x /= np.linalg.norm(x)
    return RigidTransform.from_rt(np.column_stack([x, np.cross(z, x), z]), np.asarray(through) - iso_mm * z)


def turned(d, axis, deg):
    return rotation_about(axis, deg) @ np.asarray(d, float)


@pytest.fixture(scope="module")
def render():
    """A small mono DRR of the 2 mm phantom at a pose: the AP symmetry test needs pixels."""
    from engine.drr import Projector, View

    vol, _ = build_phantom(2.0)
    with Projector(vol, backend="cpu", threads=2, mode="mono", step_mm=2.0) as proj:
        yield lambda T: proj.render(View.create(K_IMG, 128, 128, T)).raw


K_IMG = CArmModel().K(128)          # the demo C-arm's whole detector at 128 px


def test_ap_on_the_view_passes_and_5_degrees_of_roll_or_tilt_fail(render):
    target = view_target("ap")
    T = source_pose(view_direction("ap"), target)
    q = cr.ap_quality(K_IMG, T, render(T), target)
    # the patient reference frame at the view's edge (over the left iliac wing, its titanium pin
    # end-on) breaks the phantom's mirror symmetry a little: 0.023 on this raw mono DRR (0.007
    # on the console's display of the polychromatic one); without it < 0.001
    assert q.ok and q.measures["asymmetry"] < 0.03 and q.measures["tilt_deg"] < 1e-6, q.text()
    rolled = source_pose(turned(view_direction("ap"), S, 5.0), target)      # about the long axis
    q = cr.ap_quality(K_IMG, rolled, render(rolled), target)
    assert not q.ok and q.measures["asymmetry"] > cr.AP_MAX_ASYMMETRY, q.text()
    tilted = source_pose(turned(view_direction("ap"), L, 5.0), target)      # cranio-caudal
    q = cr.ap_quality(K_IMG, tilted, render(tilted), target)
    assert not q.ok and abs(q.measures["tilt_deg"] - 5.0) < 1e-6
    assert q.measures["asymmetry"] < cr.AP_MAX_ASYMMETRY                   # a tilt keeps the symmetry
    shifted = source_pose(view_direction("ap"), target + [20.0, 0.0, 0.0])
    assert not cr.ap_quality(K_IMG, shifted, render(T), target).ok          # the isocentre 20 mm off


def test_mirror_asymmetry_finds_an_off_centre_axis_and_sees_asymmetry():
    x = np.linspace(-1, 1, 256)
    img = np.exp(-((x[None, :] - 0.1) ** 2) / 0.05) + 0.3 * np.cos(6 * x[:, None])   # symmetric about x = 0.1
    assert cr.mirror_asymmetry(img) < 0.01
    lopsided = img + (x[None, :] > 0.3) * 0.8
    assert cr.mirror_asymmetry(lopsided) > 0.1


def test_inlet_on_the_view_passes_and_off_tilt_or_roll_fail():
    target = view_target("inlet")
    T = source_pose(view_direction("inlet"), target)
    q = cr.inlet_quality(K, T, target)
    assert q.ok and abs(q.measures["tilt_deg"] - INLET_TILT_DEG) < 1e-6 and q.measures["s1_s2_deg"] < 1e-6
    assert cr.inlet_quality(K, source_pose(turned(view_direction("inlet"), L, 2.0), target), target).ok
    more = source_pose(turned(view_direction("inlet"), L, -5.0), target)     # 5° more caudal
    q = cr.inlet_quality(K, more, target)
    assert not q.ok and abs(q.measures["s1_s2_deg"] - 5.0) < 1e-6
    assert not cr.inlet_quality(K, source_pose(turned(view_direction("inlet"), S, 5.0), target), target).ok
    assert not cr.inlet_quality(K, source_pose(view_direction("inlet"), target + [0, 0, 20.0]), target).ok
    assert not cr.inlet_quality(K, source_pose(view_direction("ap"), target), target).ok       # AP is no inlet


def test_teardrop_ring_closes_only_down_the_corridor():
    mid = (np.asarray(PLAN["entry"]) + np.asarray(PLAN["target"])) / 2
    d = view_direction("teardrop", "left")
    q = cr.teardrop_quality(K, source_pose(d, mid), PLAN)
    assert q.ok and q.measures["ring_open"] < 1e-6 and q.measures["angle_deg"] < 1e-6
    perp = np.cross(d, S)
    assert cr.teardrop_quality(K, source_pose(turned(d, perp, 1.5), mid), PLAN).ok
    q5 = cr.teardrop_quality(K, source_pose(turned(d, perp, 5.0), mid), PLAN)
    assert not q5.ok and 1.0 < q5.measures["ring_open"] < 1.6 and abs(q5.measures["angle_deg"] - 5.0) < 1e-6
    assert not cr.teardrop_quality(K, source_pose(d, mid + 15.0 * perp / np.linalg.norm(perp)), PLAN).ok
    assert not cr.teardrop_quality(K, source_pose(view_direction("teardrop", "right"), mid), PLAN).ok


def test_view_quality_dispatches_and_is_json_ready():
    targets = {"ap": view_target("ap"), "inlet": view_target("inlet")}
    T = source_pose(view_direction("inlet"), targets["inlet"])
    q = cr.view_quality("inlet", K, T.matrix, None, targets=targets, plan=PLAN)
    d = q.to_dict()
    assert d["ok"] and d["view"] == "inlet" and set(d["limits"]) == {"s1_s2_deg", "roll_deg", "offset_mm"}
    assert cr.json_number(float("inf")) is None and cr.json_number(1.23456) == 1.2346
    with pytest.raises(ValueError, match="view must be"):
        cr.view_quality("lateral", K, T, None, targets=targets, plan=PLAN)


# -- the cannula on the plan ------------------------------------------------------------
T_P_PRE = RigidTransform.from_rt(rotation_about([0, 0, 1], 20.0), [5.0, -150.0, -60.0])
T_S_P = RigidTransform.from_rt(rotation_about([1, 1, 0], 30.0), [100.0, 50.0, 900.0])
TOOL = Tool([0.0, 0.0, 250.0], [0.0, 0.0, 1.0])


def shots_of_the_three_views():
    mid = (np.asarray(PLAN["entry"]) + np.asarray(PLAN["target"])) / 2
    out = []
    for i, (view, d, through) in enumerate([("ap", view_direction("ap"), view_target("ap")),
                                            ("inlet", view_direction("inlet"), view_target("inlet")),
                                            ("teardrop", view_direction("teardrop", "left"), mid)]):
        T_pre = source_pose(d, through)
        out.append(SimpleNamespace(shot_id=f"00000{i + 1}", view=view, K=K, image=np.zeros((128, 128)),
                                   T_pre_source=T_pre.matrix, T_P_source=(T_P_PRE @ T_pre).matrix))
    return out


def tool_at(tip_pre, direction_pre) -> RigidTransform:
    """``T_S_T`` putting the cannula's tip at ``tip_pre`` along ``direction_pre`` (CT frame)."""
    z = np.asarray(direction_pre, float) / np.linalg.norm(direction_pre)
    x = np.cross(z, [0.3, 0.5, 0.8])
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])                 # tool z (n_tool) -> direction
    T_pre_T = RigidTransform.from_rt(R, np.asarray(tip_pre) - R @ TOOL.tip_mm)
    return T_S_P @ T_P_PRE @ T_pre_T


def test_alignment_passes_on_the_plan_and_fails_a_few_mm_or_degrees_off():
    shots = shots_of_the_three_views()
    entry, target = np.asarray(PLAN["entry"]), np.asarray(PLAN["target"])
    d = (target - entry) / np.linalg.norm(target - entry)
    a = al.alignment(shots, tool_at(entry, d), T_S_P, TOOL, PLAN)
    assert a.ok and a.score < 1e-6 and [m.view for m in a.misses] == ["ap", "inlet", "teardrop"]
    off = al.alignment(shots, tool_at(entry + [0.0, 0.0, 4.0], d), T_S_P, TOOL, PLAN)
    assert not off.ok and max(m.tip_mm for m in off.misses) > 3.0
    perp = np.cross(d, S)
    tilted = al.alignment(shots, tool_at(entry, turned(d, perp, 5.0)), T_S_P, TOOL, PLAN)
    assert not tilted.ok and max(m.tip_mm for m in tilted.misses) < 1e-6
    teardrop = tilted.misses[2]
    assert 4.0 < teardrop.axis_mm < 6.0                      # ≈ 60 mm · sin 5°, seen in full down the corridor
    assert al.alignment(shots, tool_at(entry + [0.5, 0, 0], turned(d, perp, 1.0)), T_S_P, TOOL, PLAN).ok


def test_drilled_miss_is_zero_after_drilling_along_the_plan():
    shot = shots_of_the_three_views()[2]
    entry, target = np.asarray(PLAN["entry"]), np.asarray(PLAN["target"])
    d = (target - entry) / np.linalg.norm(target - entry)
    m = al.drilled_miss(shot, tool_at(entry + 80.0 * d, d), T_S_P, TOOL, PLAN, 80.0)
    assert m.tip_mm < 1e-6 and m.axis_mm < 1e-6
    m = al.drilled_miss(shot, tool_at(entry + 80.0 * d + [3.0, 0, 0], d), T_S_P, TOOL, PLAN, 80.0)
    assert m.tip_mm > 1.0
