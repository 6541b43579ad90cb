"""Parts of 2D/3D registration with known answers: CMA-ES, the centred pose parameters,
target and in-plane errors, similarity invariances, level intrinsics, REG.yaml, overlays."""

import numpy as np
import pytest

from engine.config import load_config
from engine.configschema import ConfigError
from engine.ct.volume import Volume
from engine.geometry import RigidTransform, intrinsics, look_at, project
from engine.registration_file import read_registration, write_registration
from engine.registration_xray.checks import beam_spread_deg
from engine.registration_xray.cmaes import cmaes_minimize
from engine.registration_xray.overlay import checkerboard_arrays, edge_overlay
from engine.registration_xray.pose import (CentredPose, anatomy_centre, in_plane_error_mm,
                                           target_error_mm, target_points)
from engine.registration_xray.similarity import level_intrinsics, line_integrals, make_level


# -- CMA-ES -------------------------------------------------------------------------------
def test_cmaes_finds_the_minimum_of_an_ill_conditioned_quadratic():
    opt = np.array([3.0, -2.0, 1.0, 0.5, -4.0, 2.5])
    scale = np.array([1.0, 3.0, 10.0, 1.0, 30.0, 2.0])
    f = lambda x: float(np.sum((scale * (x - opt)) ** 2))
    r = cmaes_minimize(f, np.zeros(6), 2.0, lower=-10 * np.ones(6), upper=10 * np.ones(6),
                       max_evals=6000, rng=np.random.default_rng(1), tol_x=1e-6, tol_fun=1e-14)
    assert np.allclose(r.x, opt, atol=1e-4) and r.f < 1e-6
    assert r.stop in ("tolx", "tolfun") and r.evaluations <= 6000


def test_cmaes_stays_in_the_box_and_is_reproducible():
    f = lambda x: float(np.sum((x - 5.0) ** 2))          # the optimum lies outside the box
    seen = []

    def g(x):
        seen.append(np.array(x))
        return f(x)

    a = cmaes_minimize(g, np.zeros(3), 1.0, lower=-np.ones(3), upper=np.ones(3), max_evals=600,
                       rng=np.random.default_rng(4))
    b = cmaes_minimize(f, np.zeros(3), 1.0, lower=-np.ones(3), upper=np.ones(3), max_evals=600,
                       rng=np.random.default_rng(4))
    assert np.allclose(a.x, 1.0, atol=1e-3)                # on the bound nearest the optimum
    assert np.abs(np.array(seen)).max() <= 1.0             # never evaluated outside
    assert np.array_equal(a.x, b.x)


def test_cmaes_should_stop_ends_the_search():
    calls = []
    r = cmaes_minimize(lambda x: float(x @ x), np.ones(2), 1.0, lower=-5 * np.ones(2),
                       upper=5 * np.ones(2), max_evals=10_000, rng=np.random.default_rng(0),
                       should_stop=lambda: calls.append(1) or len(calls) > 3)
    assert r.stop == "stopped" and r.generations == 3


# -- pose parameters and errors -------------------------------------------------------------
T0 = RigidTransform.from_matrix([[0, -1, 0, 10], [1, 0, 0, -150], [0, 0, 1, -60], [0, 0, 0, 1]])
CENTRE = np.array([5.0, -12.0, -27.0])


def test_rotation_turns_about_the_anatomy_centre_and_translation_moves_in_P():
    pose = CentredPose(T0, CENTRE)
    assert np.allclose(pose.matrix(np.zeros(6)), T0.matrix)
    rot = pose.T_P_Pre([0, 0, 0, 10.0, -4.0, 7.0])
    assert np.allclose(rot @ CENTRE, T0 @ CENTRE, atol=1e-9)          # the centre stays put
    p = CENTRE + np.array([0.0, 0.0, 50.0])
    # 90° about P's x axis: a point 50 mm along Pre's z (= P's z here) goes to -y in P
    quarter = pose.T_P_Pre([0, 0, 0, 90.0, 0, 0])
    assert np.allclose(quarter @ p - T0 @ CENTRE, [0.0, -50.0, 0.0], atol=1e-9)
    moved = pose.T_P_Pre([1.0, -2.0, 3.0, 0, 0, 0])
    assert np.allclose(moved @ p - T0 @ p, [1.0, -2.0, 3.0])


def test_params_invert_the_pose():
    pose = CentredPose(T0, CENTRE)
    x = np.array([4.0, -7.0, 2.5, 12.0, -3.0, 8.0])
    assert np.allclose(pose.params(pose.T_P_Pre(x)), x, atol=1e-9)


def test_target_points_lie_40_to_70_mm_out_and_a_shift_is_its_length():
    pts = target_points(CENTRE)
    r = np.linalg.norm(pts - CENTRE, axis=1)
    assert len(pts) == 60 and np.allclose(np.sort(np.unique(np.round(r, 6))), [40, 55, 70])
    shifted = RigidTransform.from_translation([3.0, 4.0, 0.0]) @ T0
    assert target_error_mm(shifted, T0, pts) == pytest.approx(5.0)


def test_in_plane_error_sees_a_sideways_shift_and_barely_one_along_the_beam():
    K = intrinsics(1000.0, 255.5, 255.5)
    T_P_source = look_at(T0 @ CENTRE - np.array([0.0, 600.0, 0.0]), T0 @ CENTRE, [0, 0, 1])
    pts = target_points(CENTRE)
    side = RigidTransform.from_translation([5.0, 0.0, 0.0]) @ T0
    along = RigidTransform.from_translation([0.0, 5.0, 0.0]) @ T0
    assert in_plane_error_mm(K, T_P_source, T0, side, pts) == pytest.approx(5.0, rel=0.01)
    # along the beam only the magnification changes: ~r · 5 / 600 at r ≈ 40-70 mm
    assert in_plane_error_mm(K, T_P_source, T0, along, pts) < 0.6


def test_anatomy_centre_is_the_bone_centroid():
    hu = np.full((40, 40, 40), -1000, np.int16)
    hu[10:20, 24:34, 4:14] = 700
    aff = np.diag([2.0, 2.0, 2.0, 1.0])
    aff[:3, 3] = [-40.0, -40.0, -40.0]
    c = anatomy_centre(Volume(hu, aff))
    assert np.allclose(c, [-40 + 2 * 14.5, -40 + 2 * 28.5, -40 + 2 * 8.5], atol=2.0)


def test_beam_spread():
    a = look_at([0, -600, 0], [0, 0, 0], [0, 0, 1])
    b = look_at([0, -600 * np.cos(np.radians(25)), 600 * np.sin(np.radians(25))], [0, 0, 0], [0, 0, 1])
    assert beam_spread_deg([type("S", (), {"T_P_source": t}) for t in (a, b)]) == pytest.approx(25.0)


# -- levels and similarity ------------------------------------------------------------------
def test_level_intrinsics_keep_the_projection_of_a_point():
    K = intrinsics(1750.0, 255.5, 250.0)
    K2, w, h = level_intrinsics(K, 512, 500, 128)
    assert (w, h) == (128, 125)
    sx, sy = 128 / 512, 125 / 500
    T = RigidTransform.identity()
    X = np.array([[20.0, -13.0, 600.0]])
    u, v = project(K, T, X)[0][0]
    u2, v2 = project(K2, T, X)[0][0]
    assert u2 == pytest.approx((u + 0.5) * sx - 0.5) and v2 == pytest.approx((v + 0.5) * sy - 0.5)


def _smooth_image(n=256, seed=0):
    rng = np.random.default_rng(seed)
    import cv2
    return 2.0 + cv2.GaussianBlur(rng.standard_normal((n, n)), (0, 0), 6.0) * 20.0


def test_similarity_ignores_gain_offset_and_the_log():
    import cv2
    L = _smooth_image()
    K = intrinsics(1000.0, 127.5, 127.5)
    I = 900.0 * np.exp(-L) + 0.0                       # detector intensities, unknown I0
    Li, valid = line_integrals(I, "intensity")
    lv = make_level(Li, valid, K, 64, 1.0, 0.5)
    drr = cv2.resize(L, (64, 64), interpolation=cv2.INTER_AREA)
    assert lv.similarity(3.0 * drr - 7.0) == pytest.approx(1.0, abs=1e-6)
    assert lv.similarity(np.roll(drr, 3, axis=1)) < 0.9
    lv_att = make_level(L, np.ones_like(L, bool), K, 64, 1.0, 0.0)     # NCC only, attenuation image
    assert lv_att.similarity(0.5 * drr + 1.0) == pytest.approx(1.0, abs=1e-6)


def test_similarity_uses_only_the_field_of_view():
    import cv2
    L = _smooth_image(seed=2)
    yy, xx = np.mgrid[0:256, 0:256]
    fov = np.hypot(xx - 127.5, yy - 127.5) < 120
    I = np.where(fov, np.exp(-L), 0.0)
    Li, valid = line_integrals(I, "intensity")
    lv = make_level(Li, valid, intrinsics(1000.0, 127.5, 127.5), 64, 1.0, 0.5)
    drr = cv2.resize(L, (64, 64), interpolation=cv2.INTER_AREA)
    outside = ~cv2.resize(fov.astype(np.uint8), (64, 64), interpolation=cv2.INTER_NEAREST).astype(bool)
    junk = np.where(outside, 50.0 * np.random.default_rng(1).standard_normal((64, 64)), drr)
    assert not lv.mask[outside].any()
    assert lv.similarity(junk) == pytest.approx(1.0, abs=1e-3)


def test_a_field_of_view_too_small_is_an_error():
    from engine.geometry import GeometryError

    I = np.zeros((64, 64))
    I[30:34, 30:34] = 1.0
    Li, valid = line_integrals(I, "intensity")
    with pytest.raises(GeometryError, match="field of view too small"):
        make_level(Li, valid, intrinsics(500.0, 31.5, 31.5), 32, 1.0, 0.5)


# -- REG.yaml ---------------------------------------------------------------------------------
def test_reg_yaml_round_trips_and_is_a_config(tmp_path):
    T = CentredPose(T0, CENTRE).T_P_Pre([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    p = write_registration(tmp_path / "reg.yaml", T, ["made by a test"])
    assert p.read_text().startswith("# made by a test\n")
    assert np.array_equal(read_registration(p).matrix, T.matrix)
    cfg = load_config(p)
    assert cfg.registration.state == "known" and np.array_equal(cfg.registration.T_P_Pre.matrix, T.matrix)
    assert (p.stat().st_mode & 0o777) == 0o600 and not list(tmp_path.glob(".*tmp"))


@pytest.mark.parametrize("text, words", [
    ("registration: {state: unknown}", "must be 'known'"),
    ("carm: {}", "registration: missing"),
    ("registration: {state: known, T_P_Pre: [[1,0,0,0],[0,1,0,0],[0,0,1,0]]}", "shape"),
    ("registration: [1, 2", "line"),
])
def test_bad_reg_yaml_is_one_config_error(tmp_path, text, words):
    p = tmp_path / "r.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        read_registration(p)
    assert words in str(ei.value) and str(p) in str(ei.value)


# -- overlays -------------------------------------------------------------------------------------
def test_checkerboard_alternates_shot_and_drr_tiles():
    a = np.tile(np.linspace(0, 1, 64), (64, 1))
    b = a.T.copy()
    board = checkerboard_arrays(a, b, tiles=2)
    ua = np.clip((a - np.percentile(a, 1)) / (np.percentile(a, 99) - np.percentile(a, 1)), 0, 1)
    ub = ua.T
    assert np.allclose(board[:32, :32], ua[:32, :32]) and np.allclose(board[:32, 32:], ub[:32, 32:])
    assert np.allclose(board[32:, :32], ub[32:, :32]) and np.allclose(board[32:, 32:], ua[32:, 32:])
    with pytest.raises(ValueError, match="differ"):
        checkerboard_arrays(a, b[:10], tiles=2)


def test_edge_overlay_marks_a_step():
    img = np.zeros((64, 64))
    img[:, 32:] = 5.0
    e = edge_overlay(img)
    cols = np.nonzero(e.any(axis=0))[0]
    assert e.any() and cols.min() >= 29 and cols.max() <= 34


# -- shots ----------------------------------------------------------------------------------------
def test_a_shot_is_validated_and_made_from_a_session_xray_image():
    from engine.geometry import GeometryError
    from engine.registration_xray import XrayShot
    from engine.xray.source import XRayImage

    K = intrinsics(800.0, 31.5, 31.5)
    T = look_at([0, -600, 0], [0, 0, 0], [0, 0, 1])
    with pytest.raises(GeometryError, match="shot a: K: focal length"):
        XrayShot("a", np.ones((64, 64)), np.diag([0.0, 0.0, 1.0]), T)
    with pytest.raises(GeometryError, match="shot a: T_P_source: not a rigid"):
        XrayShot("a", np.ones((64, 64)), K, np.diag([1.0, 2.0, 1.0, 1.0]))
    with pytest.raises(GeometryError, match="differ in size"):
        XrayShot("a", np.ones((64, 64)), K, T, mask=np.ones((32, 32), bool))
    img = XRayImage(np.ones((64, 64), np.float32), K, 0.0, 0.1, "sim", {"fov_circle_px": [31.5, 31.5, 20.0]})
    shot = XrayShot.from_xray_image("07", img, T.matrix)
    assert shot.kind == "attenuation" and isinstance(shot.T_P_source, RigidTransform)
    assert shot.mask[31, 31] and not shot.mask[0, 0] and shot.mask.sum() == pytest.approx(np.pi * 400, rel=0.03)
