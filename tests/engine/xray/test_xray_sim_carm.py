"""Simulated C-arm: shots from the true pose (calibration error as configured), FOV mask, seeded noise."""

import dataclasses

import numpy as np
import pytest

from engine.config import ImageTransform
from engine.geometry import project
from engine.tracking.sim_or import SimOR
from engine.xray.sim_carm import SimCArm, make_drr_renderer, true_T_pre_source
from engine.xray.source import XRaySourceError, fov_mask

N = 128


class RecordingRenderer:
    """Ones plus seeded noise; remembers every pose it was asked for."""

    def __init__(self):
        self.calls = []

    def __call__(self, T_pre_source, K, width, height, rng, scene=None):
        self.calls.append((T_pre_source, np.array(K), width, height))
        self.scenes = getattr(self, "scenes", []) + [scene]
        return 1.0 + 0.1 * rng.standard_normal((height, width))


@pytest.fixture
def sim_cfg(cfg, xray_cfg):
    return xray_cfg(cfg, image_px=N)


@pytest.fixture
def sim_or(sim_cfg, clock):
    s = SimOR(sim_cfg, clock=clock)
    s.set_carm(orbital=20.0, angular=-15.0)
    return s


def test_shot_is_rendered_from_the_true_pose(sim_cfg, sim_or, clock):
    render = RecordingRenderer()
    carm = SimCArm(sim_cfg, sim_or, render)
    carm.start()
    shot = carm.shoot(view="ap")
    (T, K, w, h), = render.calls
    assert (w, h) == (N, N)
    np.testing.assert_allclose(K, sim_cfg.carm.K(N))
    np.testing.assert_allclose(T.matrix, true_T_pre_source(sim_or).matrix)
    assert shot.t_exposure == clock() and shot.exposure_s == sim_cfg.xray.exposure_s
    assert shot.meta["view"] == "ap" and shot.meta["shot"] == 1
    # what the tracking chain believes: T_S_C . T_C_Source (noise-free)
    T_believed = sim_or.T_S_Pre().inverse() @ sim_or.believed_T_S_Source()
    iso = T @ np.array([0.0, 0.0, sim_or.kinematics.source_to_isocenter_mm])
    uv_true, _ = project(K, T, [iso])
    uv_believed, _ = project(K, T_believed, [iso])
    np.testing.assert_allclose(uv_true[0], [(N - 1) / 2] * 2, atol=1e-6)
    err_mm = np.linalg.norm(uv_true - uv_believed) * sim_cfg.carm.detector_mm / N
    assert err_mm == pytest.approx(sim_cfg.xray.calibration_error_mm, rel=1e-3)
    assert carm.poll() == [shot] and carm.poll() == []
    carm.stop()


def test_fov_circle_is_black_outside(sim_cfg, sim_or):
    carm = SimCArm(sim_cfg, sim_or, RecordingRenderer())
    carm.start()
    shot = carm.shoot()
    circle = tuple(shot.meta["fov_circle_px"])
    assert circle == pytest.approx(((N - 1) / 2, (N - 1) / 2, N / 2 * 298.0 / (1536 * 0.194)))
    inside = fov_mask((N, N), circle)
    assert np.all(shot.image[~inside] == 0) and shot.image[inside].min() > 0.3
    assert shot.image[0, 0] == 0 and shot.image[N // 2, N // 2] > 0
    assert shot.image.dtype == np.float32


def test_noise_is_seeded_per_shot(sim_cfg, sim_or):
    a = SimCArm(sim_cfg, sim_or, RecordingRenderer(), seed=5)
    b = SimCArm(sim_cfg, sim_or, RecordingRenderer(), seed=5)
    c = SimCArm(sim_cfg, sim_or, RecordingRenderer(), seed=6)
    for s in (a, b, c):
        s.start()
    a1, a2, b1, c1 = a.shoot(), a.shoot(), b.shoot(), c.shoot()
    np.testing.assert_array_equal(a1.image, b1.image)
    assert not np.array_equal(a1.image, a2.image) and not np.array_equal(a1.image, c1.image)


def test_mounting_is_emulated_and_undone(sim_cfg, sim_or, xray_cfg):
    tf = ImageTransform(flip_horizontal=True, rotate_deg=90)
    plain = SimCArm(sim_cfg, sim_or, RecordingRenderer(), seed=1)
    mounted = SimCArm(xray_cfg(sim_cfg, image_to_detector=tf), sim_or, RecordingRenderer(), seed=1)
    plain.start(), mounted.start()
    p, m = plain.shoot(), mounted.shoot()
    np.testing.assert_array_equal(p.image, m.image)
    np.testing.assert_allclose(p.K, m.K)


def test_needs_start_and_a_sane_renderer(sim_cfg, sim_or, xray_cfg):
    carm = SimCArm(sim_cfg, sim_or, RecordingRenderer())
    with pytest.raises(XRaySourceError, match="not started"):
        carm.shoot()
    bad = SimCArm(sim_cfg, sim_or, lambda T, K, w, h, rng, scene=None: np.zeros((3, 3)))
    bad.start()
    with pytest.raises(XRaySourceError, match="shape"):
        bad.shoot()
    with pytest.raises(XRaySourceError, match="flips and rotations"):
        SimCArm(xray_cfg(sim_cfg, source="dicom", image_to_detector=ImageTransform(scale=0.5)),
                sim_or, RecordingRenderer())


def test_drr_renderer_adapter(sim_cfg, clock):
    pytest.importorskip("numba")
    from engine.ct.volume import Volume
    from engine.drr import Projector

    hu = np.full((24, 24, 24), -1000.0, np.float32)
    hu[6:18, 6:18, 6:18] = 600.0
    aff = np.diag([4.0, 4.0, 4.0, 1.0])
    aff[:3, 3] = -46.0
    vol = Volume(hu, aff)
    c = dataclasses.replace(sim_cfg, xray=dataclasses.replace(sim_cfg.xray, image_px=64))
    sim = SimOR(c, clock=clock, ct_center_pre=vol.center_lps())
    with Projector(vol, backend="cpu", threads=1, mode="poly", step_mm=2.0) as p:
        carm = SimCArm(c, sim, make_drr_renderer(p, c.xray.photons_per_pixel), seed=3)
        carm.start()
        shot = carm.shoot()
    img = shot.image
    assert img.shape == (64, 64) and np.all(np.isfinite(img))
    centre = img[28:36, 28:36].mean()
    assert centre > 0.5                     # the cube attenuates ...
    inside = fov_mask(img.shape, tuple(shot.meta["fov_circle_px"]))
    ring = inside & ~fov_mask(img.shape, (31.5, 31.5, 20.0))
    assert abs(img[ring].mean()) < 0.05     # ... the air around it does not (noise only)
    assert img[ring].std() > 0              # quantum noise is there

