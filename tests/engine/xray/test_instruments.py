"""Instruments in the simulated X-rays: exact chords, polychromatic steel, and the independent
check that matters — the K-wire's shadow lies on the drawn trajectory, within 1 px without a
calibration error, and off it by the calibration error with one."""

import dataclasses

import numpy as np
import pytest

from engine.augmentation import trajectory_overlay
from engine.ct.phantom import build_phantom, view_direction, view_target
from engine.drr import Projector
from engine.drr.physics import PolyModel, mass_attenuation
from engine.geometry import RigidTransform, intrinsics, look_at
from engine.kinematics import Tool, anchor_shot
from engine.tracking.sim_or import SimOR
from engine.xray.instruments import (STEEL_DENSITY, Channel, InstrumentScene, Rod, add_instruments,
                                     chord_mm, rod_chord_mm)
from engine.xray.sim_carm import SimCArm, make_drr_renderer


def test_chord_lengths_known_answers():
    o = np.array([0.0, -100.0, 0.0])
    up = np.array([[0.0, 1.0, 0.0]])
    # a rod along x through the origin, radius 2, from x = -50 to 50
    p0, p1 = (-50.0, 0.0, 0.0), (50.0, 0.0, 0.0)
    assert chord_mm(o, up, p0, p1, 2.0)[0] == pytest.approx(4.0)               # through the axis: 2r
    assert chord_mm(o + [0, 0, 1.2], up, p0, p1, 2.0)[0] == pytest.approx(2 * np.sqrt(4 - 1.44))
    assert chord_mm(o + [0, 0, 2.5], up, p0, p1, 2.0)[0] == 0.0                # misses
    assert chord_mm(o + [60, 0, 0], up, p0, p1, 2.0)[0] == 0.0                 # beyond the cap
    along = np.array([[1.0, 0.0, 0.0]])
    assert chord_mm([-80.0, 0.0, 0.5], along, p0, p1, 2.0)[0] == pytest.approx(100.0)   # down the bore
    assert chord_mm([10.0, 0.0, 0.0], along, p0, p1, 2.0)[0] == pytest.approx(40.0)     # starts inside
    assert chord_mm([80.0, 0.0, 0.0], along, p0, p1, 2.0)[0] == 0.0                     # behind the ray
    tube = Rod(p0, p1, 4.0, "pla", 1.24, r_in=1.5)
    assert rod_chord_mm(o, up, tube)[0] == pytest.approx(8.0 - 3.0)                     # both walls


def test_a_steel_wire_in_air_attenuates_as_the_physics_says():
    poly = PolyModel.for_kvp(90)
    K = intrinsics(1000.0, 31.5, 31.5)
    T = look_at([0, 0, -500.0], [0, 0, 0], up_hint=[0, -1, 0])     # source frame = CT frame, looking +z
    raw = np.zeros((64, 64), np.float32)
    paths = np.zeros((2, 64, 64), np.float32)
    wire = Rod((0.0, -40.0, 0.0), (0.0, 40.0, 0.0), 1.4, "steel", STEEL_DENSITY)    # along y, through the centre
    out = add_instruments(raw, paths, T, K, InstrumentScene((wire,)), poly)
    # the centre column crosses the wire's axis: 2.8 mm of steel; exact sum over the spectrum
    L = 0.28 * STEEL_DENSITY                                       # g/cm²
    mu = mass_attenuation("iron", poly.spectrum.energies_kev)
    expect = -np.log(np.sum(poly.weights * np.exp(-mu * L)) / poly.weights.sum())
    # pixel (31.5 +- 0.5): the ray through u = 31 passes 0.25 mm from the axis at 500 mm
    ray_off = 0.5 / 1000.0 * 500.0
    L_off = 2 * np.sqrt(1.4 ** 2 - ray_off ** 2) / 10 * STEEL_DENSITY
    expect_off = -np.log(np.sum(poly.weights * np.exp(-mu * L_off)) / poly.weights.sum())
    assert out[31, 31] == pytest.approx(expect_off, rel=2e-3) and expect_off < expect
    assert out[31, 0] == 0.0 and out[0, 31] > 0                    # beside the wire nothing; along it, steel
    assert 2.0 < expect < 4.0                                      # beam hardening: far below mono μL ≈ 8


def test_a_drilled_channel_removes_bone_along_its_chord():
    from engine.ct.volume import Volume
    from engine.drr.physics import MaterialModel

    hu = np.full((40, 40, 40), 1000.0, np.float32)                 # a block of bone, 1 mm voxels
    aff = np.eye(4)
    aff[:3, 3] = -19.5
    vol = Volume(hu, aff)
    poly, mat = PolyModel.for_kvp(90), MaterialModel()
    K = intrinsics(1000.0, 15.5, 15.5)
    T = look_at([0, 0, -500.0], [0, 0, 0], up_hint=[0, -1, 0])
    bone = np.full((32, 32), 40 * (0.0005886 * 1000 + 1.03) / 10, np.float32)       # g/cm² through 40 mm
    paths = np.stack([np.zeros_like(bone), bone])
    raw = poly.neglog(paths).astype(np.float32)
    ch = Channel((0.0, -30.0, 0.0), (0.0, 30.0, 0.0), 1.4)
    out = add_instruments(raw, paths, T, K, InstrumentScene((), (ch,)), poly, vol, mat)
    centre, beside = out[15:17, 15:17].mean(), out[15:17, 2].mean()
    assert beside == pytest.approx(raw[15, 2])                     # off the channel: unchanged
    assert centre < raw[15, 15]                                    # less bone where the channel runs
    removed = 2.8 / 40 * raw[15, 15]                               # about 2.8 of the 40 mm of bone
    assert raw[15, 15] - centre == pytest.approx(removed, rel=0.35)


@pytest.fixture(scope="module")
def phantom():
    return build_phantom(2.0)


def wire_offset_px(cfg, phantom, calibration_error_mm, seed=6):
    """Shoot an AP X-ray of the cannula at the left plan's entry (drilled 40 mm in), find the
    wire's shadow in the image; returns (its distance (px) from the drawn trajectory, the
    shift the calibration error predicts across the line (px), the shot). Seed 6's error
    falls almost across the wire (seed 0's along it, where no offset could be seen)."""
    vol, plans = phantom
    cfg = dataclasses.replace(
        cfg, xray=dataclasses.replace(cfg.xray, image_px=384, calibration_error_mm=calibration_error_mm,
                                      photons_per_pixel=1e7),
        tracking=dataclasses.replace(cfg.tracking, sim=dataclasses.replace(cfg.tracking.sim, noise_mm=0.0,
                                                                           noise_deg=0.0, seed=seed)))
    sim = SimOR(cfg, clock=lambda: 0.0, ct_center_pre=vol.center_lps())
    plan = plans["left"]
    e, t = np.asarray(plan["entry"]), np.asarray(plan["target"])
    d = (t - e) / np.linalg.norm(t - e)
    sim.set_tool_pose(e - 10 * d, d, frame="pre")
    sim.begin_drilling()
    sim.set_tool_pose(e + 40 * d, d, frame="pre")
    sim.end_drilling()
    sim.aim_carm(view_direction("ap"), view_target("ap"))
    with Projector(vol, backend="cpu", threads=cfg.threads.numba) as proj:
        carm = SimCArm(cfg, sim, make_drr_renderer(proj, cfg.xray.photons_per_pixel))
        carm.start()
        shot = carm.shoot()
        carm.stop()
    # the drawn trajectory, from the tracked (believed) poses as the console draws it
    T_P_source = anchor_shot(sim.T_S_P(), sim.believed_T_S_Source() @ cfg.carm.T_C_Source.inverse(),
                             cfg.carm.T_C_Source)
    tool = Tool(cfg.tool.tip_mm, cfg.tool.n_tool)
    ov = trajectory_overlay(shot.K, shot.image.shape, T_P_source, sim.T_S_T(), sim.T_S_P(), tool,
                            length_mm=-150.0, samples=61)          # along the wire, behind the tip
    # the wire's shadow: the steel ridge above the smooth anatomy; its centre line's signed
    # distance from the drawn line (a straight line: the projection of the axis), attenuation-weighted
    from scipy.ndimage import median_filter

    raw = np.asarray(shot.image, np.float64)
    ridge = np.clip(raw - median_filter(raw, size=21), 0, None)
    axis = ov.axis[np.all(np.isfinite(ov.axis), axis=1)]
    a, b = axis[0], axis[-1]
    u = (b - a) / np.linalg.norm(b - a)
    n = np.array([-u[1], u[0]])
    ys, xs = np.mgrid[:raw.shape[0], :raw.shape[1]]
    rel = np.stack([xs - a[0], ys - a[1]], -1)
    along, across = rel @ u, rel @ n
    band = (np.abs(across) < 10) & (along > 5) & (along < np.linalg.norm(b - a) - 5) & (ridge > 0)
    assert band.sum() > 100
    w = ridge[band] ** 2                                         # the steel dominates the weights
    measured = float(np.sum(w * across[band]) / np.sum(w))
    shot.meta["drawn_axis"] = ov.axis                              # (for the product check's test)
    # the prediction: where the wire's middle projects from the true vs the believed source
    from engine.geometry import project

    T_true = sim.T_S_Pre().inverse() @ sim.true_T_S_Source()
    T_believed = sim.T_S_Pre().inverse() @ sim.believed_T_S_Source()
    mid = [e - 50 * d]
    predicted = float((project(shot.K, T_true, mid)[0][0] - project(shot.K, T_believed, mid)[0][0]) @ n)
    return measured, predicted, shot


def test_the_wire_lies_on_the_drawn_trajectory_without_calibration_error(cfg, phantom):
    off, predicted, shot = wire_offset_px(cfg, phantom, 0.0)
    assert abs(off) <= 1.0 and abs(predicted) < 1e-6, off


def test_the_autopilots_wire_check_agrees_with_this_measurement(cfg, phantom):
    from engine.autopilot.alignment import wire_offset_px as product_check

    off, _, shot = wire_offset_px(cfg, phantom, 1.7)
    sim_axis = shot.meta["drawn_axis"]
    got, n = product_check(shot.image, sim_axis)
    assert n > 30 and got == pytest.approx(abs(off), abs=0.3)
    assert product_check(np.zeros((64, 64)), sim_axis) == (None, 0)              # no wire, no claim


def test_with_a_calibration_error_the_wire_is_off_the_trajectory_by_it(cfg, phantom):
    off, predicted, _ = wire_offset_px(cfg, phantom, 1.7)
    assert abs(predicted) > 1.5                                    # the error falls across the wire here
    assert off == pytest.approx(predicted, abs=0.5), (off, predicted)


def test_an_aluminium_ball_in_air_attenuates_as_the_physics_says():
    """The calibration phantom's sphere: at the pixel whose ray passes through its centre the
    chord is its diameter (the 3x3 sub-pixel rays pass <= 0.24 mm off it: 2 sqrt(r² - d²));
    the value is the exact polychromatic sum for that much aluminium; far off it, nothing."""
    from engine.xray.instruments import Ball

    poly = PolyModel.for_kvp(90)
    K = intrinsics(1000.0, 31.0, 31.0)
    T = look_at([0, 0, -500.0], [0, 0, 0], up_hint=[0, -1, 0])
    ball = Ball((0.0, 0.0, 100.0), 5.75, "aluminium", 2.70)        # 600 mm from the source
    out = add_instruments(np.zeros((64, 64), np.float32), np.zeros((2, 64, 64), np.float32), T, K,
                          InstrumentScene(balls=(ball,)), poly)
    mu = mass_attenuation("aluminium", poly.spectrum.energies_kev)
    offs = np.array([-1, 0, 1]) / 3 / 1000.0 * 600.0               # sub-pixel ray offsets at the ball (mm)
    d2 = (offs[:, None] ** 2 + offs[None, :] ** 2).ravel()
    L = np.mean(2 * np.sqrt(5.75 ** 2 - d2)) / 10 * 2.70            # g/cm², the mean sub-pixel chord
    expect = -np.log(np.sum(poly.weights * np.exp(-mu * L)) / poly.weights.sum())
    assert out[31, 31] == pytest.approx(expect, rel=1e-4)
    r_px = 1000.0 * 5.75 / 600.0                                   # the shadow's radius: ~9.6 px
    assert out[31, 31 + int(r_px) + 2] == 0.0 and out[31, 31 + int(r_px) - 2] > 0.0
    assert 0.5 < expect < 1.5                                      # 11.5 mm of aluminium


def test_without_the_patient_a_shot_shows_the_instruments_in_air(cfg):
    """The table cleared: the renderer never asks the projector (the patient is absent) and a
    noise-free shot is the instruments on a zero background."""
    from engine.xray.instruments import Ball

    class NoProjector:                     # fails if the patient were rendered
        poly = PolyModel.for_kvp(90)
        volume = materials = None

        def render(self, *a, **k):
            raise AssertionError("the patient is not on the table")

    render = make_drr_renderer(NoProjector(), photons_per_pixel=1e12, electronic_sigma=0.0)
    K = intrinsics(1000.0, 31.0, 31.0)
    T = look_at([0, 0, -500.0], [0, 0, 0], up_hint=[0, -1, 0])
    scene = InstrumentScene(balls=(Ball((0.0, 0.0, 100.0), 5.75, "aluminium", 2.70),), patient=False)
    img = render(T, K, 64, 64, np.random.default_rng(0), scene)
    assert abs(img[0, 0]) < 1e-3 and img[31, 31] > 0.5
