"""Mobile C-arm kinematics with known answers, limits, inverse kinematics, views, calibration error."""

from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest

from engine.geometry import project
from engine.tracking.calibration_error import calibration_error_transform, isocenter_reprojection_error_mm
from engine.tracking.carm_kinematics import CArmJoints, CArmKinematics, CArmLimitError
from engine.views import view_direction
from engine.tracking.sim_or import SimOR

K = CArmKinematics()


def angle(a, b):
    return np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def test_home_is_an_upward_ap_beam_through_the_isocentre():
    j = CArmJoints()
    T = K.source_pose(j)
    assert np.allclose(T.R[:, 2], [0, 0, 1])
    assert np.allclose(K.isocenter(j), [0, 0, 1000])
    assert np.allclose(T.t, [0, 0, 400])
    assert np.allclose(T.R[:, 0], [0, 1, 0]) and np.allclose(T.R[:, 1], [-1, 0, 0])   # left right, head up


def test_angular_tilts_the_beam_in_the_sagittal_plane():
    d = K.beam_direction(CArmJoints(angular=25.0))
    assert abs(d[1]) < 1e-12                  # stays in the x-z (sagittal) plane
    assert abs(angle(d, [0, 0, 1]) - 25.0) < 1e-9 and d[0] > 0   # + = cranial
    assert K.beam_direction(CArmJoints(angular=-25.0))[0] < 0


def test_orbital_90_is_a_lateral_beam_and_orbital_tilts_toward_the_sides():
    d = K.beam_direction(CArmJoints(orbital=90.0))
    assert np.allclose(d, [0, 1, 0])           # horizontal, across the table (patient left)
    assert np.allclose(K.beam_direction(CArmJoints(orbital=-90.0)), [0, -1, 0])
    d = K.beam_direction(CArmJoints(orbital=30.0))
    assert abs(d[0]) < 1e-12 and abs(angle(d, [0, 0, 1]) - 30) < 1e-9


def test_translations_and_wigwag_move_the_isocentre_as_built():
    base = K.isocenter(CArmJoints())
    assert np.allclose(K.isocenter(CArmJoints(lift=300)) - base, [0, 0, 100])
    assert np.allclose(K.isocenter(CArmJoints(inout=150)) - base, [0, 50, 0])
    iso = K.isocenter(CArmJoints(wigwag=10.0))
    col = np.array([*K.column_xy, iso[2]])
    assert abs(np.linalg.norm(iso - col) - np.linalg.norm(base - col)) < 1e-9   # swings about the column
    assert iso[0] < 0                                                             # +wig-wag is right-handed about +z


def random_joints(rng):
    return CArmJoints(orbital=rng.uniform(-80, 80), angular=rng.uniform(-60, 60), lift=rng.uniform(0, 450),
                      wigwag=rng.uniform(-12, 12), inout=rng.uniform(0, 200))


def test_isocentre_stays_on_the_principal_ray_and_ik_round_trips():
    rng = np.random.default_rng(3)
    for _ in range(50):
        j = random_joints(rng)
        T = K.source_pose(j)
        assert np.allclose(T.t + 600.0 * T.R[:, 2], K.isocenter(j))
        j2 = K.solve(T.R[:, 2], K.isocenter(j))
        assert np.allclose(list(asdict(j2).values()), list(asdict(j).values()), atol=1e-6)


def test_ik_for_an_unreachable_point_slides_the_isocentre_along_the_ray():
    p = np.array([0.0, 300.0, 1000.0])      # beyond the in/out travel
    j = K.solve([0, 1, 0], p)
    T = K.source_pose(j)
    off = p - T.t
    assert np.linalg.norm(off - (off @ T.R[:, 2]) * T.R[:, 2]) < 1e-3   # the ray still passes through p


def test_limits_are_enforced(cfg, clock):
    with pytest.raises(CArmLimitError, match="orbital"):
        K.limits.check(CArmJoints(orbital=100.0))
    sim = SimOR(cfg, clock=clock)
    with pytest.raises(CArmLimitError, match="wigwag"):
        sim.set_carm(wigwag=13.0)
    with pytest.raises(ValueError, match="unknown"):
        sim.set_carm(tilt=3)
    assert sim.carm_joints() == CArmJoints()                  # unchanged after a refusal
    assert sim.move_carm(orbital=120.0).orbital == 95.0       # nudges stop at the limit
    assert sim.move_carm(lift=-1000).lift == 0.0
    assert abs(K.solve([0, 0, -1], [0, 0, 1000]).angular) == 180.0   # beam down: the C turned over
    narrow = CArmKinematics(limits=replace(K.limits, angular=(-45.0, 45.0)))
    with pytest.raises(CArmLimitError, match="angular"):
        narrow.solve([0, 0, -1], [0, 0, 1000])


def test_standard_views_in_the_ct_frame():
    ap = view_direction("ap")
    assert np.allclose(ap, [0, 1, 0])                          # anterior -> posterior (prone, source below)
    inlet = view_direction("inlet")
    assert abs(angle(inlet, ap) - 25) < 1e-9 and inlet[2] < 0  # caudal
    plan = {"entry": [40.0, 60.0, 10.0], "target": [100.0, -20.0, -30.0]}     # lateral, anterior, caudal
    td = view_direction("teardrop", plan)
    assert np.allclose(td, np.subtract(plan["entry"], plan["target"]) / np.linalg.norm(np.subtract(plan["entry"], plan["target"])))
    assert td[0] < 0 and td[1] > 0 and td[2] > 0               # medial, posterior, cephalad
    rotated = view_direction("ap", posterior_pre=[0, 0.8, 0.6], superior_pre=[0, -0.6, 0.8])
    assert np.allclose(rotated, [0, 0.8, 0.6])                 # a pelvis scanned tilted
    with pytest.raises(ValueError):
        view_direction("teardrop")
    with pytest.raises(ValueError):
        view_direction("lateral")


def test_aim_carm_puts_the_principal_ray_through_the_ct_point(cfg, clock):
    sim = SimOR(cfg, clock=clock, ct_center_pre=(10.0, -20.0, 30.0))
    target = np.array([40.0, 0.0, 10.0])
    plans = {"left": {"entry": [30.0, 50.0, 0.0], "target": [90.0, -10.0, -40.0]},
             "right": {"entry": [-30.0, 50.0, 0.0], "target": [-90.0, -10.0, -40.0]}}
    for view, side in [("ap", None), ("inlet", None), ("teardrop", "left"), ("teardrop", "right")]:
        d = view_direction(view, plans.get(side))
        sim.aim_carm(d, target)
        T_pre_src = sim.T_S_Pre().inverse() @ sim.true_T_S_Source()
        assert angle(T_pre_src.R[:, 2], d) < 1e-6
        iso = T_pre_src @ np.array([0, 0, 600.0])
        assert np.linalg.norm(iso - target) < 1e-6


def test_calibration_error_gives_the_specified_reprojection_error_at_the_isocentre(cfg, clock):
    sim = SimOR(cfg, clock=clock)
    Kmat = cfg.carm.K()
    for joints in [CArmJoints(), CArmJoints(orbital=30, angular=-20, wigwag=5, lift=100, inout=50)]:
        sim.set_carm(**asdict(joints))
        true, believed = sim.true_T_S_Source(), sim.believed_T_S_Source()
        iso = true @ np.array([0.0, 0.0, cfg.carm.source_to_isocenter_mm])
        (uv_t,), _ = project(Kmat, true, iso[None])
        (uv_b,), _ = project(Kmat, believed, iso[None])
        err_mm = np.linalg.norm(uv_t - uv_b) * cfg.carm.pixel_spacing_mm
        assert abs(err_mm - cfg.xray.calibration_error_mm) < 0.05 * cfg.xray.calibration_error_mm
        # the tracked chain really gives the believed pose
        assert np.allclose((sim._T_S_C() @ cfg.carm.T_C_Source).matrix, believed.matrix)
    E = calibration_error_transform(0.0, 1020, 600)
    assert isocenter_reprojection_error_mm(E, 1020, 600) == 0.0
    for seed in range(5):
        E = calibration_error_transform(2.5, 1020, 600, seed)
        assert abs(isocenter_reprojection_error_mm(E, 1020, 600) - 2.5) < 1e-6


SHARED_PELVIS = Path(__file__).resolve().parents[4] / "shared" / "data" / "pelvis"   # ../shared beside the repo


@pytest.mark.skipif(not (SHARED_PELVIS / "teardrop_left.mrk.json").exists(), reason="shared mean pelvis not present")
@pytest.mark.parametrize("side", ["left", "right"])
def test_teardrop_view_looks_down_the_mean_pelvis_corridor(side):
    import json

    pts = json.loads((SHARED_PELVIS / f"teardrop_{side}.mrk.json").read_text())["markups"][0]["controlPoints"]
    a, b = (np.array(p["position"]) for p in pts)
    aiis, post = (a, b) if a[1] < b[1] else (b, a)          # trust coordinates: AIIS is the anterior end
    corridor = post - aiis                                  # anterior -> posterior, like the beam
    from engine.ct.phantom import view_direction as phantom_view

    true_side = "left" if aiis[0] > 0 else "right"          # LPS +x is the patient's left
    # the phantom's teardrop (along its ground-truth plan) looks down the real mean pelvis's corridor
    assert angle(phantom_view("teardrop", true_side), corridor) < 15.0
