"""View guidance (engine/guidance.py): the C-arm model's inverse, target joints, the move left
with known answers, zero at the target, return to a stored pose, a real C-arm's base from a
reference pose, and the model residual that shows a wrong base."""

from dataclasses import asdict, replace

import numpy as np
import pytest

from engine.geometry import RigidTransform, rotation_about
from engine.guidance import (Guide, base_from_reference, follow, joint_difference, standard_target,
                             stored_target, view_centres)
from engine.tracking.carm_kinematics import JOINTS, CArmJoints, CArmKinematics, CArmLimitError
from engine.tracking.sim_or import R_S_LPS, SimOR

KIN = CArmKinematics()
T_C_SOURCE = RigidTransform.from_rt(rotation_about([1, 2, 3], 7.0), [120.0, 5.0, -900.0])
PLAN = {"entry": [27.7, 42.0, 35.3], "target": [78.0, -29.7, -13.0]}
CENTRES = {"ap": np.array([0.0, -14.5, -9.0]), "inlet": np.array([0.0, -2.0, 40.0])}
# the CT in the room as the simulated OR lays it: prone, head toward +x, its origin at (0, 0, 1000)
T_S_PRE = RigidTransform.from_rt(R_S_LPS, [0.0, 0.0, 1000.0])
T_S_P = RigidTransform.from_rt(rotation_about([0, 0, 1], 20.0), [30.0, -40.0, 1100.0])
T_P_PRE = T_S_P.inverse() @ T_S_PRE


class G:
    inlet_tilt_deg, posterior_pre, superior_pre = 25.0, (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)


def carm_marker_at(joints, T_S_Base=RigidTransform.identity(), kin=KIN):
    """The tracked gantry marker pose whose chain (``T_S_C · T_C_Source``) is the model's pose."""
    return T_S_Base @ kin.source_pose(joints) @ T_C_SOURCE.inverse()


def values(j):
    return np.array(list(asdict(j).values()))


def by_joint(reading):
    return {d.joint: d for d in reading.deltas}


def test_inverse_kinematics_round_trips_the_forward_model_with_no_residual():
    rng = np.random.default_rng(7)
    for _ in range(100):
        j = CArmJoints(orbital=rng.uniform(-85, 85), angular=rng.uniform(-170, 170), lift=rng.uniform(0, 450),
                       wigwag=rng.uniform(-12, 12), inout=rng.uniform(0, 200))
        back, residual = KIN.inverse(KIN.source_pose(j))
        assert np.allclose(values(back), values(j), atol=1e-9) and residual < 1e-6


def test_standard_targets_have_the_hand_computed_joints():
    g = Guide(KIN, T_C_SOURCE, RigidTransform.identity())
    # centres on the room's x = 0 (the CT's z = 0): no wig-wag, so the beam's tilt is all angular
    centres = {"ap": np.array([0.0, -14.5, 0.0]), "inlet": np.array([0.0, -2.0, 0.0])}
    ap = g.target_joints(standard_target("ap", None, CENTRES, G), T_S_PRE, RigidTransform.identity())
    assert abs(ap.orbital) < 1e-9 and abs(ap.angular) < 1e-9           # prone: P is room +z, the home beam
    assert np.allclose(KIN.isocenter(ap), T_S_PRE @ CENTRES["ap"])
    inlet = g.target_joints(standard_target("inlet", None, centres, G), T_S_PRE, RigidTransform.identity())
    assert abs(inlet.wigwag) < 1e-9 and abs(inlet.orbital) < 1e-9
    assert abs(inlet.angular + 25.0) < 1e-9                            # 25° caudal = angular -25°
    td = standard_target("teardrop", PLAN, CENTRES, G)
    assert np.allclose(td.centre_pre, (np.array(PLAN["entry"]) + PLAN["target"]) / 2)
    tj = g.target_joints(td, T_S_PRE, RigidTransform.identity())
    d = np.subtract(PLAN["entry"], PLAN["target"])
    assert np.allclose(KIN.beam_direction(tj), R_S_LPS @ d / np.linalg.norm(d), atol=1e-12)
    with pytest.raises(ValueError, match="plan"):
        standard_target("teardrop", None, CENTRES, G)


def test_deltas_are_zero_at_the_target_pose_and_the_moves_left_otherwise():
    g = Guide(KIN, T_C_SOURCE, RigidTransform.identity(), tol_deg=1.0, tol_mm=5.0)
    target = standard_target("teardrop", PLAN, CENTRES, G)
    tj = g.target_joints(target, T_S_P, T_P_PRE)
    at = g.reading(1.0, "left", target, tj, carm_marker_at(tj))
    assert at.status == "ok" and at.reached
    assert all(abs(d.delta) < 1e-9 for d in at.deltas), [d.delta for d in at.deltas]
    assert at.model_residual_deg < 1e-6
    # moved off by known amounts: the deltas are the way back, in each joint's unit
    off = replace(tj, orbital=tj.orbital + 3.0, angular=tj.angular - 5.0, lift=tj.lift + 10.0,
                  wigwag=tj.wigwag + 0.5, inout=tj.inout - 4.0)
    r = by_joint(g.reading(2.0, "left", target, tj, carm_marker_at(off)))
    assert abs(r["orbital"].delta + 3.0) < 1e-9 and r["orbital"].unit == "deg" and not r["orbital"].reached
    assert abs(r["angular"].delta - 5.0) < 1e-9 and r["angular"].hint == "cranial"
    assert abs(r["lift"].delta + 10.0) < 1e-9 and r["lift"].unit == "mm" and r["lift"].hint == "down"
    assert abs(r["inout"].delta - 4.0) < 1e-9 and r["inout"].reached                # within 5 mm
    swivel = KIN.reach_mm + off.inout                                                 # the isocentre's radius
    assert abs(r["wigwag"].delta + swivel * np.radians(0.5)) < 1e-9 and r["wigwag"].unit == "mm"
    # following the raw joint deltas lands on the target
    j = g.reading(3.0, "left", target, tj, carm_marker_at(off)).joints_delta
    assert np.allclose(values(follow(off, j)), values(tj), atol=1e-9)


def test_angles_wrap_the_short_way():
    d = joint_difference(CArmJoints(angular=179.0), CArmJoints(angular=-179.0))
    assert abs(d.angular + 2.0) < 1e-12
    assert joint_difference(CArmJoints(angular=-179.0), CArmJoints(angular=179.0)).angular == pytest.approx(2.0)


def test_the_simulated_or_at_the_target_joints_reads_zero(cfg, clock):
    """The tracked chain end to end: the simulated OR's marker (no noise, no calibration
    error) at the target joints gives deltas of zero to rounding."""
    sim = SimOR(cfg, clock=clock, ct_center_pre=(0.0, 0.0, 0.0))
    sim.set_faults(noise=False, dropouts=False, calibration_error=False)
    g = Guide.from_config(cfg, RigidTransform.identity())
    target = standard_target("inlet", None, CENTRES, cfg.guidance)
    T_P_Pre = sim.T_P_Pre_true
    tj = g.target_joints(target, sim.T_S_P(), T_P_Pre)
    sim.set_carm(**asdict(tj))
    T_S_C = sim.believed_T_S_Source() @ cfg.carm.T_C_Source.inverse()
    r = g.reading(0.0, None, target, tj, T_S_C)
    assert r.reached and max(abs(d.delta) for d in r.deltas) < 1e-9


def test_return_to_a_stored_pose_targets_the_joints_it_was_taken_at():
    g = Guide(KIN, T_C_SOURCE, RigidTransform.identity())
    j1 = CArmJoints(orbital=31.0, angular=-22.0, lift=180.0, wigwag=2.0, inout=90.0)
    T_S_C1 = carm_marker_at(j1)
    T_P_source = T_S_P.inverse() @ T_S_C1 @ T_C_SOURCE           # the shot, anchored on the patient
    target = stored_target("teardrop", "000003", T_P_source.matrix)
    tj = g.target_joints(target, T_S_P)                           # no registration needed
    assert np.allclose(values(tj), values(j1), atol=1e-9)
    j2 = CArmJoints(orbital=0.0, angular=0.0, lift=250.0, wigwag=-3.0, inout=120.0)
    r = g.reading(0.0, "left", target, tj, carm_marker_at(j2))
    assert r.mode == "return" and r.shot_id == "000003" and not r.reached
    assert np.allclose(values(r.joints_delta), values(j1) - values(j2), atol=1e-9)
    assert g.reading(0.0, "left", target, tj, T_S_C1).reached


def test_a_real_carms_base_from_one_reference_pose_gives_the_same_guidance():
    T_S_Base = RigidTransform.from_rt(rotation_about([0.1, 0.2, 1.0], 35.0), [-800.0, 1500.0, -200.0])
    ref = CArmJoints(orbital=0.0, angular=0.0, lift=150.0, wigwag=1.0, inout=60.0)   # read off its display
    base = base_from_reference(KIN, carm_marker_at(ref, T_S_Base) @ T_C_SOURCE, ref)
    assert np.allclose(base.matrix, T_S_Base.matrix, atol=1e-9)
    g = Guide(KIN, T_C_SOURCE, base)
    target = standard_target("ap", None, CENTRES, G)
    T_S_P_here = T_S_Base @ T_S_P                                # the patient in this tracker's frame
    tj = g.target_joints(target, T_S_P_here, T_P_PRE)
    now = CArmJoints(orbital=10.0, angular=5.0, lift=200.0, wigwag=0.0, inout=100.0)
    r = g.reading(0.0, None, target, tj, carm_marker_at(now, T_S_Base))
    reference = Guide(KIN, T_C_SOURCE, RigidTransform.identity())
    tj0 = reference.target_joints(target, T_S_P, T_P_PRE)
    r0 = reference.reading(0.0, None, target, tj0, carm_marker_at(now))
    assert np.allclose([d.delta for d in r.deltas], [d.delta for d in r0.deltas], atol=1e-6)


def test_a_base_turned_on_the_floor_shows_as_model_residual():
    turned = RigidTransform.from_rt(rotation_about([0, 0, 1], 5.0), [0.0, 0.0, 0.0])
    g = Guide(KIN, T_C_SOURCE, RigidTransform.identity())          # believes the base did not move
    _, residual = g.joints_now(carm_marker_at(CArmJoints(), turned))
    assert abs(residual - 5.0) < 1e-6                              # AP: the turn is a roll about the beam


def test_a_view_out_of_reach_is_refused_with_the_joint():
    g = Guide(KIN, T_C_SOURCE, RigidTransform.identity())
    narrow = Guide(CArmKinematics(limits=replace(KIN.limits, angular=(-10.0, 10.0))), T_C_SOURCE,
                   RigidTransform.identity())
    target = standard_target("inlet", None, CENTRES, G)
    g.target_joints(target, T_S_PRE, RigidTransform.identity())
    with pytest.raises(CArmLimitError, match="angular"):
        narrow.target_joints(target, T_S_PRE, RigidTransform.identity())


def test_view_centres_of_the_phantom_and_of_a_ct_with_plans():
    from engine.ct.phantom import view_target

    c = view_centres(None, [1, 2, 3], phantom=True)
    assert np.allclose(c["ap"], view_target("ap")) and np.allclose(c["inlet"], view_target("inlet"))
    plans = {"left": {"entry": [20, 40, 30], "target": [80, -30, -10]},
             "right": {"entry": [-20, 40, 30], "target": [-80, -30, -10]}}
    assert np.allclose(view_centres(plans, [1, 2, 3])["ap"], [0, 5, 10])
    assert np.allclose(view_centres(None, [1, 2, 3])["inlet"], [1, 2, 3])
    assert set(JOINTS) == {"orbital", "angular", "lift", "wigwag", "inout"}
