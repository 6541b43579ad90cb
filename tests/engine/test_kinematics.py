"""The kinematic chain (paper eqs. 4-7) and patient-anchored shots, with known answers."""

import numpy as np
import pytest

from engine.geometry import GeometryError, RigidTransform, intrinsics, look_at, project
from engine.kinematics import (T_T_source_live, T_T_source_on_shot, T_pre_source, Tool, anchor_shot,
                               project_cannula, tool_in_ct)

K = intrinsics(5258.0, 767.5, 767.5)   # SDD 1020 mm / 0.194 mm pixels


def hand_scene():
    """An OR laid out so every answer can be worked by hand (the numbers in the tests).

    CT -> patient marker: shifted by (0, -150, -60), no rotation (as default.yaml).
    Patient marker in the room: turned 90 deg about z ((x, y, z) -> (-y, x, z)), at
    (100, 200, 900); so CT point (x, y, z) is at room (250 - y, 200 + x, 840 + z).
    X-ray source: 600 mm above the CT origin, at room (250, 200, 1440), looking straight down:
    axes x = room +x, y = room -y, z = room -z (a 180 deg turn about x).
    C-arm marker: T_C_Source is (120, 0, -900), no rotation, so the marker is at
    (250 - 120, 200, 1440 - 900) = (130, 200, 540) with the source's rotation.
    Tool: tip 250 mm along the marker's +z; marker unrotated at (250, 210, 590), so the tip
    is at room (250, 210, 840) = CT point (10, 0, 0), the axis pointing up (room +z).
    """
    flip_x = RigidTransform.from_axis_angle([1, 0, 0], 180)
    T_P_Pre = RigidTransform.from_translation([0, -150, -60])
    T_S_P = RigidTransform.from_axis_angle([0, 0, 1], 90, t=[100, 200, 900])
    T_C_Source = RigidTransform.from_translation([120, 0, -900])
    T_S_C = RigidTransform.from_rt(flip_x.R, [130, 200, 540])
    T_S_T = RigidTransform.from_translation([250, 210, 590])
    return T_P_Pre, T_S_P, T_S_C, T_C_Source, T_S_T, Tool(tip_mm=[0, 0, 250.0], n_tool=[0, 0, 1.0])


def test_source_pose_in_the_ct_is_the_hand_computed_one():
    T_P_Pre, T_S_P, T_S_C, T_C_Source, _, _ = hand_scene()
    T = T_pre_source(T_P_Pre, T_S_P, T_S_C, T_C_Source)
    np.testing.assert_allclose(T.t, [0, 0, 600], atol=1e-9)           # 600 mm above the CT origin
    # source axes in the CT: x (room +x) = CT -y, y (room -y) = CT -x, z (room -z) = CT -z
    np.testing.assert_allclose(T.R, [[0, -1, 0], [-1, 0, 0], [0, 0, -1]], atol=1e-12)


def test_ct_points_land_on_hand_computed_pixels():
    """f = 5258 px: a point 600 mm in front lands f * offset / depth pixels off centre."""
    T = T_pre_source(*hand_scene()[:4])
    X_pre = [[0, 0, 0],       # on the principal ray
             [10, 0, 0],      # room +y 10 mm -> source -y: 5258 * 10 / 600 = 87.633 px up
             [0, 20, 30]]     # room x -20 mm, 570 mm deep: 5258 * 20 / 570 = 184.491 px left
    uv, ok = project(K, T, X_pre)
    assert ok.all()
    np.testing.assert_allclose(uv, [[767.5, 767.5], [767.5, 679.8667], [583.0088, 767.5]], atol=1e-4)


def test_live_cannula_lands_on_hand_computed_pixels():
    T_P_Pre, T_S_P, T_S_C, T_C_Source, T_S_T, tool = hand_scene()
    uv, ok = project_cannula(K, T_T_source_live(T_S_T, T_S_C, T_C_Source), tool, [0.0, 60.0])
    # tip: the CT point (10, 0, 0) above (679.8667); 60 mm up the axis it is 540 mm deep:
    # 767.5 - 5258 * 10 / 540 = 670.1296
    assert ok.all()
    np.testing.assert_allclose(uv, [[767.5, 679.8667], [767.5, 670.1296]], atol=1e-4)
    # anchored right after capture, the shot shows the tool where the live chain does
    T_P_source = anchor_shot(T_S_P, T_S_C, T_C_Source)
    np.testing.assert_allclose(T_P_source.t, [0, -150, 540], atol=1e-9)   # = CT (0, 0, 600) in P
    uv_shot, _ = project_cannula(K, T_T_source_on_shot(T_S_T, T_S_P, T_P_source), tool, [0.0, 60.0])
    np.testing.assert_allclose(uv_shot, uv, atol=1e-9)


def test_tool_in_ct_places_tip_and_axis_at_known_ct_values():
    T_P_Pre, T_S_P, _, _, T_S_T, tool = hand_scene()
    T_pre_T = tool_in_ct(T_P_Pre, T_S_P, T_S_T)
    np.testing.assert_allclose(T_pre_T @ np.asarray(tool.tip_mm), [10, 0, 0], atol=1e-9)
    np.testing.assert_allclose(T_pre_T.R @ np.asarray(tool.n_tool), [0, 0, 1], atol=1e-12)


def scene():
    """A generic OR (oblique poses) for the invariance tests below."""
    T_P_Pre = RigidTransform.from_axis_angle([0, 0, 1], 10, t=[5, -150, -60])
    T_S_P = RigidTransform.from_axis_angle([1, 0, 0], 20, t=[100, 200, 900])
    T_S_Pre = T_S_P @ T_P_Pre
    iso = T_S_Pre @ np.array([0.0, 0.0, 0.0])
    T_S_Source = look_at(iso - 600 * np.array([0, 0, 1.0]), iso, up_hint=[0, 1, 0])
    T_C_Source = RigidTransform.from_axis_angle([0, 1, 0], 5, t=[120, 0, -900])
    T_S_C = T_S_Source @ T_C_Source.inverse()
    T_S_T = RigidTransform.from_axis_angle([1, 1, 0], 35, t=iso + [30, -20, 10])
    tool = Tool(tip_mm=[0, 0, 250.0], n_tool=[0, 0, 1.0])
    return T_P_Pre, T_S_P, T_S_C, T_C_Source, T_S_T, tool, T_S_Source


def test_anchored_shot_is_invariant_to_tracker_motion():
    """Moving the tracker (world) while patient, C-arm and tool keep their relative poses
    gives identical projections on the captured shot."""
    T_P_Pre, T_S_P, T_S_C, T_C_Source, T_S_T, tool, _ = scene()
    T_P_source = anchor_shot(T_S_P, T_S_C, T_C_Source)
    s = np.linspace(0, 90, 10)
    uv0, _ = project_cannula(K, T_T_source_on_shot(T_S_T, T_S_P, T_P_source), tool, s)
    M = RigidTransform.from_axis_angle([0.2, 1, 0.3], 47, t=[-300, 80, 15])   # tracker moves
    T_S2_P, T_S2_T = M @ T_S_P, M @ T_S_T
    uv1, _ = project_cannula(K, T_T_source_on_shot(T_S2_T, T_S2_P, T_P_source), tool, s)
    assert np.allclose(uv0, uv1, atol=1e-9)
    # and the live chain is invariant too when the C-arm is also seen by the moved tracker
    live0, _ = project_cannula(K, T_T_source_live(T_S_T, T_S_C, T_C_Source), tool, s)
    live1, _ = project_cannula(K, T_T_source_live(T_S2_T, M @ T_S_C, T_C_Source), tool, s)
    assert np.allclose(live0, live1, atol=1e-9)
    assert np.allclose(uv0, live0, atol=1e-9)   # right after capture, shot and live agree


def test_anchored_shot_follows_the_patient():
    """When patient (marker + anatomy) and tool move together after the shot, the overlay
    stays where the anatomy is; the live C-arm chain would not."""
    _, T_S_P, T_S_C, T_C_Source, T_S_T, tool, _ = scene()
    T_P_source = anchor_shot(T_S_P, T_S_C, T_C_Source)
    Mv = RigidTransform.from_axis_angle([0, 0, 1], 5, t=[20, 0, 0])
    uv_before, _ = project_cannula(K, T_T_source_on_shot(T_S_T, T_S_P, T_P_source), tool, [0, 50])
    uv_after, _ = project_cannula(K, T_T_source_on_shot(Mv @ T_S_T, Mv @ T_S_P, T_P_source), tool, [0, 50])
    assert np.allclose(uv_before, uv_after, atol=1e-9)
    uv_live, _ = project_cannula(K, T_T_source_live(Mv @ T_S_T, T_S_C, T_C_Source), tool, [0, 50])
    assert np.abs(uv_live - uv_before).max() > 10


def test_tool_axis_must_be_unit():
    with pytest.raises(GeometryError, match="unit"):
        Tool(tip_mm=[0, 0, 0], n_tool=[0, 0, 2])
    with pytest.raises(GeometryError, match="finite"):
        Tool(tip_mm=[np.nan, 0, 0], n_tool=[0, 0, 1])
