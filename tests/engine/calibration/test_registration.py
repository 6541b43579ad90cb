"""CT-to-patient registration with known answers: the rigid fit, paired points (FRE, collinear
refusal and warning), Slicer markups, and the reference frame found in a CT of
0.8 x 0.8 x 1.5 mm voxels with 20 HU noise among a rod, a bone block, a larger ball and skin
markers; target error at the phantom's S2AI corridors."""

import json

import numpy as np
import pytest

from engine.calibration import CalibrationError
from engine.calibration.ct_spheres import find_spheres
from engine.calibration.marker_ct import PATIENT_MARKER, add_reference_frame, default_frame_pose
from engine.calibration.markups import read_fiducials
from engine.calibration.registration import (fit_rigid, match_marker, register_markers,
                                             register_points, touched_point)
from engine.ct.phantom import ground_truth_plans
from engine.ct.volume import Volume
from engine.geometry import RigidTransform, pose_distance, rotation_about

SPACING = np.array([0.8, 0.8, 1.5])
LO, HI = np.array([0.0, 100.0, 25.0]), np.array([130.0, 150.0, 120.0])


def grid(lo=LO, hi=HI):
    shape = tuple(int(n) for n in np.round((hi - lo) / SPACING) + 1)
    aff = np.diag([*SPACING, 1.0])
    aff[:3, 3] = lo
    pts = np.stack(np.meshgrid(*[lo[a] + SPACING[a] * np.arange(shape[a]) for a in range(3)],
                               indexing="ij"), axis=-1)
    return np.full(shape, -1000.0, np.float32), aff, pts


def distractors(hu, pts):
    """A 8 mm aluminium rod, a 20 mm ball, 2 and 4 mm metal skin markers, a bone block."""
    def ball(c, r):
        return np.sum((pts - c) ** 2, axis=-1) <= r * r
    a, b = np.array([10.0, 110.0, 32.0]), np.array([70.0, 110.0, 32.0])
    t = np.clip(((pts - a) @ (b - a)) / ((b - a) @ (b - a)), 0, 1)
    hu[np.sum((pts - (a + t[..., None] * (b - a))) ** 2, axis=-1) <= 16.0] = 2500
    hu[ball([100.0, 112.0, 45.0], 10.0)] = 2500
    hu[ball([40.0, 104.0, 70.0], 1.0)] = 3000
    hu[ball([80.0, 104.0, 95.0], 2.0)] = 3000
    block = np.all((pts >= [20.0, 104.0, 85.0]) & (pts <= [50.0, 118.0, 112.0]), axis=-1)
    hu[block] = 1400


@pytest.fixture(scope="module")
def ct_with_frame():
    hu, aff, pts = grid()
    distractors(hu, pts)
    vol = add_reference_frame(Volume(hu, aff), default_frame_pose())
    noisy = vol.hu + np.random.default_rng(0).normal(0.0, 20.0, vol.shape)
    return Volume(np.rint(noisy).astype(np.int16), aff)


def test_fit_rigid_recovers_a_known_transform_and_never_a_reflection():
    rng = np.random.default_rng(1)
    T = RigidTransform.from_rt(rotation_about([1, -2, 0.5], 73.0), [10.0, -40.0, 5.0])
    src = rng.normal(size=(6, 3)) * 50
    assert np.allclose(fit_rigid(src, T @ src).matrix, T.matrix, atol=1e-9)
    mirrored = src * [-1.0, 1.0, 1.0]
    assert np.linalg.det(fit_rigid(src, mirrored).R) == pytest.approx(1.0)


def test_paired_points_fre_per_point_and_touched_tip():
    rng = np.random.default_rng(2)
    T = RigidTransform.from_rt(rotation_about([0, 0, 1], 30.0), [5.0, 6.0, 7.0])
    ct = rng.normal(size=(5, 3)) * 40
    reg = register_points(ct, T @ ct, names=list("abcde"))
    assert reg.fre_mm < 1e-9 and np.allclose(reg.T_P_Pre.matrix, T.matrix)
    p = T @ ct
    p[3] += [2.0, 0.0, 0.0]
    reg = register_points(ct, p)
    assert int(np.argmax(reg.residuals_mm)) == 3 and reg.fre_mm > 0.5
    assert reg.to_json()["method"] == "points"
    T_S_T = RigidTransform.from_translation([0.0, 0.0, 100.0])
    T_S_P = RigidTransform.from_axis_angle([0, 0, 1], 90.0)
    assert np.allclose(touched_point(T_S_T, T_S_P, [1.0, 0.0, 0.0]), [0.0, -1.0, 100.0])


def test_collinear_fiducials_are_refused_and_nearly_collinear_ones_warned():
    line = np.array([[0.0, 0, 0], [50, 0, 0], [100, 0, 0]])
    with pytest.raises(CalibrationError, match="on a line"):
        register_points(line, line + 10)
    near = line + [[0, 0, 0], [0, 5.0, 0], [0, 0, 0]]          # 5 mm off a 100 mm line
    reg = register_points(near, near + 10)
    assert reg.warnings and "collinear" in reg.warnings[0]
    with pytest.raises(CalibrationError, match="at least 3"):
        register_points(line[:2], line[:2])


def test_slicer_markups_in_lps_and_ras(tmp_path):
    def write(name, system, pts, status="defined"):
        cps = [{"label": f"F{i}", "position": p, "positionStatus": status} for i, p in enumerate(pts)]
        doc = {"markups": [{"type": "Line", "controlPoints": []},
                           {"type": "Fiducial", "coordinateSystem": system, "controlPoints": cps}]}
        (tmp_path / name).write_text(json.dumps(doc))
        return tmp_path / name
    labels, p = read_fiducials(write("a.mrk.json", "LPS", [[1, 2, 3], [4, 5, 6]]))
    assert labels == ["F0", "F1"] and np.allclose(p, [[1, 2, 3], [4, 5, 6]])
    _, p = read_fiducials(write("b.mrk.json", "RAS", [[1, 2, 3]]))
    assert np.allclose(p, [[-1, -2, 3]])
    with pytest.raises(CalibrationError, match="no defined points"):
        read_fiducials(write("c.mrk.json", "LPS", [[1, 2, 3]], status="undefined"))


def test_the_frame_is_found_and_the_rod_ball_bone_and_skin_markers_are_not(ct_with_frame):
    found = find_spheres(ct_with_frame, 11.5)
    truth = default_frame_pose() @ np.array(PATIENT_MARKER["spheres_mm"])
    c = np.array([s.centre_mm for s in found.spheres])
    assert len(c) == 4
    d = np.linalg.norm(c[:, None] - truth[None], axis=2).min(axis=1)
    assert d.max() < 0.1
    text = " ".join(found.rejected)
    assert "(100, 112, 45)" in text or "20." in text                 # the larger ball
    assert len(found.rejected) >= 3                                   # ball, rod, bone


def test_the_coarse_search_finds_what_the_full_grid_finds(ct_with_frame):
    """Candidates are searched on a 1.6 x 1.6 x 1.5 mm copy (block-averaged) and measured on the
    CT's own voxels: the same spheres within 0.01 mm as a search on the full grid."""
    coarse, full = find_spheres(ct_with_frame, 11.5), find_spheres(ct_with_frame, 11.5, search_voxel_mm=0)
    a = np.array(sorted(s.centre_mm for s in coarse.spheres))
    b = np.array(sorted(s.centre_mm for s in full.spheres))
    assert a.shape == b.shape == (4, 3) and np.abs(a - b).max() < 0.01


def test_registration_target_error_at_the_s2ai_corridor(ct_with_frame, check_schema):
    reg = register_markers(ct_with_frame, PATIENT_MARKER)
    truth = default_frame_pose().inverse()
    assert reg.fre_mm < 0.2 and sorted(reg.partner) == [0, 1, 2, 3] and not reg.warnings
    for side, plan in ground_truth_plans().items():
        e, t = np.array(plan["entry"]), np.array(plan["target"])
        pts = e + np.linspace(0.0, 1.0, 21)[:, None] * (t - e)
        tre = np.linalg.norm(reg.T_P_Pre @ pts - truth @ pts, axis=1)
        assert tre.max() <= 0.5, side
    assert pose_distance(reg.T_P_Pre, truth)[1] <= 0.25
    check_schema(reg.to_json(), "register")


def test_a_ct_without_the_frame_is_refused():
    hu, aff, pts = grid()
    distractors(hu, pts)
    with pytest.raises(CalibrationError, match=r"0 sphere\(s\) of the frame found.*at least 3"):
        register_markers(Volume(hu, aff), PATIENT_MARKER)


def test_three_of_four_spheres_still_register_with_a_warning():
    hu, aff, _ = grid(lo=np.array([0.0, 120.0, 25.0]))
    vol = add_reference_frame(Volume(hu, aff), default_frame_pose())
    k0 = int(np.ceil((40.0 - 0.0) / SPACING[0]))                      # cut sphere 0 (x = 21) away
    aff2 = aff.copy()
    aff2[0, 3] = k0 * SPACING[0]
    cropped = Volume(vol.hu[k0:], aff2)
    reg = register_markers(cropped, PATIENT_MARKER)
    assert sorted(reg.partner) == [1, 2, 3] and "3 of the marker's 4" in reg.warnings[0]
    assert pose_distance(reg.T_P_Pre, default_frame_pose().inverse())[0] < 0.2


def test_ambiguous_and_symmetric_geometries_are_refused():
    m = np.array(PATIENT_MARKER["spheres_mm"])
    two_frames = np.vstack([m, m + [0.0, 300.0, 0.0]])
    with pytest.raises(CalibrationError, match="ambiguous"):
        match_marker(two_frames, m)
    square = {"spheres_mm": [[0, 0, 0], [0, 50, 0], [0, 50, 50], [0, 0, 50]], "sphere_diameter_mm": 11.5}
    hu, aff, _ = grid()
    with pytest.raises(CalibrationError, match="symmetric"):
        register_markers(Volume(hu, aff), square)


def test_fiducials_touched_one_at_a_time():
    from engine.calibration.registration import FiducialRegistration

    T_P_Pre = RigidTransform.from_rt(rotation_about([0, 1, 1], 25.0), [3.0, -4.0, 10.0])
    ct = np.array([[0.0, 0, 0], [80, 0, 0], [0, 60, 0], [10, 10, 50]])
    T_S_P = RigidTransform.from_translation([0.0, 0.0, 900.0])
    tip = np.array([0.0, 0.0, 250.0])
    wiz = FiducialRegistration(["a", "b", "c", "d"], ct)
    for name, p in zip("abc", T_P_Pre @ ct[:3]):
        T_S_T = RigidTransform.from_translation(T_S_P @ p - tip)     # tool held upright on it
        wiz.touch(name, T_S_T, T_S_P, tip)
    assert wiz.remaining == ["d"]
    reg = wiz.result()
    assert reg.fre_mm < 1e-9 and np.allclose(reg.T_P_Pre.matrix, T_P_Pre.matrix, atol=1e-9)
    assert reg.names == ("a", "b", "c")
    with pytest.raises(CalibrationError, match="no CT fiducial"):
        wiz.touch("z", T_S_P, T_S_P, tip)
