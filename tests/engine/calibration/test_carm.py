"""C-arm source calibration on synthetic shots with known T_C_Source (rendered analytically):
accuracy with and without noise, refused and dropped shots, K refinement, too few shots."""

import numpy as np
import pytest

from engine.calibration import CalibrationError
from engine.calibration.carm import CalibrationPhantom, CArmCalibrator, CArmOptions
from engine.calibration.synthetic import ShotStyle, calibration_poses, make_calibration
from engine.geometry import RigidTransform, pose_distance, scale_intrinsics

PX = 256


def calibrate(cal, K=None, **opts):
    c = CArmCalibrator(CalibrationPhantom(cal.spheres_mm, cal.sphere_diameter_mm),
                       cal.K if K is None else K, options=CArmOptions(**opts))
    reports = [c.add_shot(name, img, a, b) for name, img, a, b in cal.shots]
    return c, reports


def test_noise_free_shots_recover_the_source_and_can_be_fed_one_at_a_time():
    cal = make_calibration(9, image_px=PX, seed=11, style=ShotStyle(photons=0))
    c, reports = calibrate(cal)
    assert all(r.reason is None and len(r.detection.blobs) == 4 for r in reports)
    res = c.solve()
    d_mm, d_deg = pose_distance(res.T_C_Source, cal.T_C_Source)
    assert d_mm < 0.5 and d_deg < 0.2
    assert res.n_used == 9 and res.rms_px < 0.1
    # mm at the isocentre = px * SID / f
    assert res.rms_mm_iso == pytest.approx(res.rms_px * 600.0 / cal.K[0, 0], rel=1e-6)
    for s in res.shots:                     # predicted and found shadows agree, sphere by sphere
        assert np.abs(s.predicted_uv - s.uv).max() < 0.3
    # a wizard's view: three shots already give an answer, the rest refine it
    c3 = CArmCalibrator(c.phantom, cal.K)
    for name, img, a, b in cal.shots[:3]:
        c3.add_shot(name, img, a, b)
    assert pose_distance(c3.solve().T_C_Source, cal.T_C_Source)[0] < 1.0


def test_tracker_and_image_noise_stay_within_the_issue_bounds(check_schema):
    cal = make_calibration(9, image_px=PX, seed=101, noise_mm=0.15, noise_deg=0.05)
    res = calibrate(cal)[0].solve()
    d_mm, d_deg = pose_distance(res.T_C_Source, cal.T_C_Source)
    assert d_mm < 1.5 and d_deg < 0.5
    assert 0 < res.std_mm < 2.0 and res.n_used >= 8
    check_schema(res.to_json(), "calibrate-carm")
    # taking the tracked poses as exact (no bundle adjustment) is the worse estimator here
    plain = calibrate(cal, tracker_noise_mm=0.0, tracker_noise_deg=0.0)[0].solve()
    assert pose_distance(plain.T_C_Source, cal.T_C_Source)[0] > d_mm


def _poses_with(change):
    poses = calibration_poses(9, seed=5)
    T_S_Cali, T_S_C, T_S_Source = poses[4]
    poses[4] = change(T_S_Cali, T_S_C, T_S_Source)
    return poses


def test_a_shot_with_a_sphere_outside_the_field_of_view_is_refused_with_its_reason():
    def off_centre(T_S_Cali, T_S_C, T_S_Source):        # 75 mm along the image's u axis
        shift = RigidTransform.from_translation(75.0 * T_S_Source.R[:, 0])
        return shift @ T_S_Cali, T_S_C, T_S_Source
    cal = make_calibration(9, image_px=PX, seed=5, poses=_poses_with(off_centre))
    res = calibrate(cal)[0].solve()
    bad = res.shots[4]
    assert not bad.used and bad.rms_px is None
    assert "sphere shadows" in bad.reason and ("field of view" in bad.reason)
    assert res.n_used == 8 and pose_distance(res.T_C_Source, cal.T_C_Source)[0] < 0.5


def test_a_shot_whose_tracked_pose_is_off_is_dropped_and_listed():
    cal = make_calibration(9, image_px=PX, seed=7, style=ShotStyle(photons=0))
    name, img, T_S_Cali, T_S_C = cal.shots[2]
    cal.shots[2] = (name, img, T_S_Cali, RigidTransform.from_translation([4.0, -3.0, 0.0]) @ T_S_C)
    res = calibrate(cal)[0].solve()
    assert [s.name for s in res.shots if not s.used] == [name]
    assert "dropped" in res.shots[2].reason and res.shots[2].rms_px > 3.0
    assert pose_distance(res.T_C_Source, cal.T_C_Source)[0] < 0.5


def test_too_few_usable_shots_is_a_clear_refusal():
    cal = make_calibration(2, image_px=PX, seed=3, style=ShotStyle(photons=0))
    with pytest.raises(CalibrationError, match="2 usable shot.*at least 3 needed"):
        calibrate(cal)[0].solve()


def test_refine_k_recovers_a_wrong_focal_length_and_principal_point():
    cal = make_calibration(9, image_px=PX, seed=13, style=ShotStyle(photons=0))
    K_wrong = cal.K.copy()
    K_wrong[0, 0] *= 1.03
    K_wrong[1, 1] *= 1.03
    K_wrong[:2, 2] += [4.0, -3.0]
    fixed = calibrate(cal, K_wrong)[0].solve()
    refined = calibrate(cal, K_wrong, refine_k=True)[0].solve()
    # a wrong f hides in the source's depth: the reprojection stays small, the pose is off
    assert fixed.rms_px < 0.5 and pose_distance(fixed.T_C_Source, cal.T_C_Source)[0] > 5.0
    assert refined.k_refined and refined.rms_px < 0.1
    assert abs(refined.K[0, 0] / cal.K[0, 0] - 1) < 0.003
    assert np.abs(refined.K[:2, 2] - cal.K[:2, 2]).max() < 1.0
    assert pose_distance(refined.T_C_Source, cal.T_C_Source)[0] < 1.0


def test_phantom_geometry_is_checked():
    with pytest.raises(CalibrationError, match="4 to 6 points"):
        CalibrationPhantom(np.zeros((3, 3)), 10.0)
    with pytest.raises(CalibrationError, match="closer than 1.5 diameters"):
        CalibrationPhantom(np.array([[0, 0, 0], [10, 0, 0], [0, 50, 0], [0, 0, 50.0]]), 11.5)
    assert scale_intrinsics(np.eye(3), 1.0).shape == (3, 3)
