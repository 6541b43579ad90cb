"""Sphere shadows: found at their analytic projections (sub-pixel) in 8/16-bit images of
either polarity with a brightness gradient and noise; the FOV circle; cut and missing spheres."""

import numpy as np
import pytest

from engine.calibration.blobs import detect_fov, find_sphere_shadows, to_float_image
from engine.calibration.synthetic import CALI_SPHERES_MM, ShotStyle, render_shot
from engine.geometry import RigidTransform, intrinsics, project, rotation_about

N = 256
K = intrinsics(1020 / (297.98 / N), (N - 1) / 2, (N - 1) / 2)     # a 256 px image of the detector
RADIUS = (4.0, 30.0)


def shot(t=(0.0, -20.0, 600.0), deg=20.0, style=ShotStyle(), seed=0):
    T = RigidTransform.from_rt(rotation_about([1, 2, 3], deg), t)
    img = render_shot(K, N, N, T, CALI_SPHERES_MM, 11.5, style, np.random.default_rng(seed))
    uv, _ = project(K, RigidTransform.identity(), T @ np.array(CALI_SPHERES_MM))
    return img, uv


def errors(det, uv):
    d = np.linalg.norm(det.uv[:, None, :] - uv[None], axis=2)
    return d.min(axis=1)


@pytest.mark.parametrize("style, tol", [
    (ShotStyle(photons=0), 0.06),
    (ShotStyle(), 0.15),                                         # 16 bit, raw: shadows dark
    (ShotStyle(bits=8, polarity="dark", photons=5000), 0.2),     # 8 bit, attenuation display
    (ShotStyle(gradient=0.6), 0.15),                             # a strong heel effect
])
def test_shadows_found_at_their_projections(style, tol):
    img, uv = shot(style=style)
    det = find_sphere_shadows(img, RADIUS)
    assert len(det.blobs) == 4 and not det.cut and not det.rejected
    assert errors(det, uv).max() < tol
    # the expected radius: f r / z (~8.4 px at 600 mm)
    assert all(7.0 < b.radius_px < 10.5 for b in det.blobs)
    assert det.polarity == ("bright" if style.polarity == "dark" else "dark")
    assert img.dtype == (np.uint8 if style.bits == 8 else np.uint16)


def test_fov_circle_is_found_and_absent_without_a_mask():
    img, _ = shot(style=ShotStyle(fov_fraction=0.9))
    cx, cy, r = detect_fov(to_float_image(img))
    assert abs(cx - 127.5) < 0.5 and abs(cy - 127.5) < 0.5 and abs(r - 0.45 * N) < 1.0
    img, uv = shot(style=ShotStyle(fov_fraction=0))
    assert detect_fov(to_float_image(img)) is None
    assert len(find_sphere_shadows(img, RADIUS).blobs) == 4


def test_a_sphere_outside_the_field_of_view_leaves_three():
    img, uv = shot(t=(45.0, -35.0, 600.0), deg=0.0)       # sphere 1 lands off the detector
    assert np.hypot(*(uv[1] - 127.5)) > 130
    det = find_sphere_shadows(img, RADIUS)
    assert len(det.blobs) == 3 and errors(det, uv).max() < 0.2


def test_a_sphere_cut_by_the_fov_edge_is_reported_not_used():
    img, uv = shot(t=(22.0, -20.0, 600.0), deg=0.0)       # sphere 1 straddles the FOV edge
    r_fov = 0.97 * N / 2
    assert abs(np.hypot(*(uv[1] - 127.5)) - r_fov) < 6
    det = find_sphere_shadows(img, RADIUS)
    assert len(det.blobs) == 3 and len(det.cut) == 1
    assert np.hypot(*(np.array(det.cut[0]) - uv[1])) < 10


def test_polarity_can_be_forced_and_bad_images_refused():
    img, uv = shot()
    assert len(find_sphere_shadows(img, RADIUS, polarity="bright").blobs) == 0   # wrong way round
    assert len(find_sphere_shadows(img, RADIUS, polarity="dark").blobs) == 4
    with pytest.raises(ValueError, match="polarity"):
        find_sphere_shadows(img, RADIUS, polarity="up")
    with pytest.raises(ValueError, match="2D image"):
        to_float_image(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="NaN"):
        to_float_image(np.full((16, 16), np.nan))
