"""Pivot and spin calibration with known tips and axes: exact without noise, within 0.5 mm at
0.25 mm tracker noise, outliers dropped, too little rotation and one-axis motion refused, the
axis oriented the same whatever the order, and the divot check measuring a known error."""

import numpy as np
import pytest

from engine.calibration import CalibrationError
from engine.calibration.pivot import (PivotCalibrator, divot_check, pivot_calibration,
                                      rotation_spread_deg, spin_calibration)
from engine.calibration.synthetic_tool import TIP_MM, pivot_poses, spin_poses
from engine.geometry import RigidTransform, rotation_about

PIVOT = (100.0, -50.0, 900.0)


def test_noise_free_pivot_is_exact():
    r = pivot_calibration(pivot_poses(30, seed=1))
    assert np.allclose(r.tip_mm, TIP_MM, atol=1e-6) and np.allclose(r.pivot_mm, PIVOT, atol=1e-6)
    assert r.rms_mm < 1e-6 and r.n_dropped == 0


def test_tip_within_half_a_millimetre_at_a_quarter_millimetre_of_tracker_noise():
    r = pivot_calibration(pivot_poses(100, noise_mm=0.25, seed=7))
    assert np.linalg.norm(r.tip_mm - TIP_MM) < 0.5
    # the RMS residual is the 3D noise at the tip: 0.25 mm here (no rotation noise)
    assert 0.15 < r.rms_mm < 0.35


def test_outliers_are_dropped_and_counted():
    poses = pivot_poses(60, noise_mm=0.1, seed=3)
    for k in (5, 17, 40):                          # the tip slipped 4 mm in three samples
        poses[k] = RigidTransform.from_translation([4.0, 0.0, 0.0]) @ poses[k]
    r = pivot_calibration(poses)
    assert r.n_dropped == 3 and not r.used[[5, 17, 40]].any()
    assert np.linalg.norm(r.tip_mm - TIP_MM) < 0.2


def test_too_little_rotation_is_refused_with_the_spread_and_what_is_needed():
    poses = pivot_poses(40, cone_deg=4.0, spin_range_deg=4.0, seed=2)
    spread = rotation_spread_deg(np.stack([p.R for p in poses]))
    assert spread < 15
    with pytest.raises(CalibrationError, match=rf"spread {spread:.1f} deg, at least 15 deg needed"):
        pivot_calibration(poses)
    assert pivot_calibration(poses, min_spread_deg=spread - 1).spread_deg == pytest.approx(spread)


def test_rotation_about_one_axis_only_is_refused():
    with pytest.raises(CalibrationError, match="one axis only"):
        pivot_calibration(spin_poses(40))
    with pytest.raises(CalibrationError, match="10 needed"):
        pivot_calibration(pivot_poses(5))


def test_spin_gives_the_axis_oriented_toward_the_drilling_side_in_either_order():
    n = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    tip = 240.0 * n + np.array([3.0, 4.0, 0.0]) - (np.array([3.0, 4.0, 0.0]) @ n) * n
    piv, spin = pivot_poses(50, tip_mm=tip, n_tool=n, seed=4), spin_poses(30, tip_mm=tip, n_tool=n, seed=5)
    a, b = PivotCalibrator(), PivotCalibrator()
    for T in piv:
        a.add_pivot_pose(T)
    for T in spin:
        a.add_spin_pose(T)
        b.add_spin_pose(T)                         # b: spin first, pivot afterwards
    for T in piv:
        b.add_pivot_pose(T)
    sa, sb = a.spin(), b.spin()
    assert np.allclose(sa.n_tool, n, atol=1e-6) and np.allclose(sb.n_tool, n, atol=1e-6)
    assert sa.tip_motion_mm < 1e-6 and sa.rms_deg < 1e-4
    unoriented = spin_calibration(spin)
    assert abs(abs(unoriented.n_tool @ n) - 1) < 1e-9 and not unoriented.oriented
    p = a.progress()
    assert p["pivot_poses"] == 50 and p["spin_poses"] == 30 and p["spin_spread_deg"] > 170


def test_spin_refusals():
    with pytest.raises(CalibrationError, match="did not turn enough"):
        spin_calibration(spin_poses(20, spin_deg=8.0))
    with pytest.raises(CalibrationError, match="level with the marker"):
        spin_calibration(spin_poses(20, tip_mm=(30.0, 0.0, 0.0)), tip_mm=(30.0, 0.0, 0.0))


def test_divot_check_measures_a_known_tip_error_in_either_frame():
    divot_S = np.array([250.0, 20.0, 870.0])
    poses = pivot_poses(20, pivot_S=divot_S, cone_deg=10.0, seed=9)
    wrong_tip = np.asarray(TIP_MM) + [0.0, 0.0, 1.5]   # 1.5 mm along the shaft
    c = divot_check(poses, wrong_tip, divot_S)
    # each sample is 1.5 mm off along its shaft; the shafts tilt <= 10 deg, so the mean offset
    # is 1.5 mm x the mean cosine
    assert c.frame == "S" and 1.5 * np.cos(np.radians(10)) < c.error_mm < 1.5
    assert c.max_mm == pytest.approx(1.5) and c.n == 20
    T_S_Ref = RigidTransform.from_rt(rotation_about([1, 1, 0], 40.0), [30.0, -20.0, 800.0])
    divot_ref = T_S_Ref.inverse() @ divot_S
    c = divot_check(poses, TIP_MM, divot_ref, T_S_Ref)
    assert c.frame == "reference" and c.error_mm < 1e-9
    cal = PivotCalibrator()
    for T in pivot_poses(30, seed=10):
        cal.add_pivot_pose(T)
    for T in poses:
        cal.add_check_pose(T, T_S_Ref)
    assert cal.check(divot_ref).error_mm < 1e-6
