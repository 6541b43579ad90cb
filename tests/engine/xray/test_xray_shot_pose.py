"""Shot poses per DESIGN.md "Time": median of the 200 ms before the exposure, moved / stale flags."""

import dataclasses

import numpy as np
import pytest

from engine.geometry import RigidTransform, rotation_about
from engine.tracking.source import PoseSample
from engine.tracking.state import MarkerStates
from engine.xray.shot_pose import shot_poses

RATE = 60.0


def pose(x=0.0, y=0.0, z=0.0, deg=0.0):
    return RigidTransform.from_rt(rotation_about([0, 0, 1], deg), [x, y, z])


def feed(states, marker, t0, t1, at, noise_mm=0.0, seed=0):
    """Samples at RATE from t0 to t1 with pose ``at(t)`` plus tracker noise."""
    rng = np.random.default_rng(seed)
    ts = np.arange(t0, t1, 1.0 / RATE)
    states.update(PoseSample(marker, RigidTransform.from_translation(at(t).t + rng.normal(0, noise_mm, 3))
                             @ RigidTransform.from_rt(at(t).R, [0, 0, 0]), float(t), True) for t in ts)


@pytest.fixture
def states(cfg):
    return MarkerStates([cfg.markers.carm, cfg.markers.patient, cfg.markers.tool], stale_after_s=0.5,
                        clock=lambda: 0.0)


def test_median_of_the_window_and_anchor(states, cfg):
    # Hand-built rig: C-arm marker at (10, 20, 1000), not rotated; the source 120 mm along
    # x and 900 mm below it (T_C_Source), so at (130, 20, 100) in the room. The patient
    # marker sits at (-5, 0, 900) turned 90 deg about z: in its frame that source point is
    # Rz(-90) (130 + 5, 20, 100 - 900) = (20, -135, -800), the principal ray (room +z) stays
    # +z and the detector's u axis (room +x) becomes -y.
    cfg = dataclasses.replace(cfg, carm=dataclasses.replace(
        cfg.carm, T_C_Source=RigidTransform.from_translation([120.0, 0.0, -900.0])))
    C, P = pose(10, 20, 1000), pose(-5, 0, 900, deg=90)
    feed(states, cfg.markers.carm, 9.0, 10.5, lambda t: C, noise_mm=0.05, seed=1)
    feed(states, cfg.markers.patient, 9.0, 10.5, lambda t: P, noise_mm=0.05, seed=2)
    feed(states, cfg.markers.tool, 9.0, 10.5, lambda t: pose(0, 0, 10 * t))   # the tool may move
    sp = shot_poses(states, 10.0, cfg)
    assert not sp.moved and not sp.stale and sp.flags == frozenset() and sp.overlay_ok
    assert np.linalg.norm(sp.T_S_C.t - C.t) < 0.05 and np.linalg.norm(sp.T_S_P.t - P.t) < 0.05
    assert np.linalg.norm(sp.T_P_source.t - [20.0, -135.0, -800.0]) < 0.1      # two markers' noise
    np.testing.assert_allclose(sp.T_P_source.R[:, 2], [0.0, 0.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(sp.T_P_source.R[:, 0], [0.0, -1.0, 0.0], atol=1e-9)
    assert set(sp.tracker_poses) == {cfg.markers.carm, cfg.markers.patient, cfg.markers.tool}
    assert sp.tracker_poses[cfg.markers.tool].moved               # reported, not flagged
    assert sp.tracker_poses[cfg.markers.carm].n_samples == pytest.approx(0.2 * RATE, abs=1)


def test_carm_moving_in_the_window_flags_moved(states, cfg):
    feed(states, cfg.markers.carm, 9.0, 10.5, lambda t: pose(max(0.0, t - 9.85) * 8.0, 0, 1000))
    feed(states, cfg.markers.patient, 9.0, 10.5, lambda t: pose(0, 0, 900))
    sp = shot_poses(states, 10.0, cfg)                  # 1.2 mm over the last 150 ms
    assert sp.moved and not sp.stale and not sp.overlay_ok and sp.T_P_source is not None
    assert any("CarmToTracker: moved" in r for r in sp.reasons)
    assert sp.flags == frozenset({"moved"})
    still = shot_poses(states, 9.8, cfg)                # before the motion started
    assert not still.moved


def test_patient_marker_stale_or_never_seen(states, cfg):
    feed(states, cfg.markers.carm, 9.0, 10.5, lambda t: pose(0, 0, 1000))
    feed(states, cfg.markers.patient, 8.0, 9.5, lambda t: pose(0, 0, 900))   # gone 0.5 s before
    sp = shot_poses(states, 10.0, cfg)
    assert sp.stale and not sp.moved and not sp.overlay_ok
    assert sp.T_S_P is not None                         # last known pose kept for the record
    assert any("PatientToTracker: stale" in r for r in sp.reasons)
    fresh = MarkerStates([cfg.markers.carm], clock=lambda: 0.0)
    feed(fresh, cfg.markers.carm, 9.0, 10.5, lambda t: pose(0, 0, 1000))
    sp = shot_poses(fresh, 10.0, cfg)
    assert sp.stale and sp.T_S_P is None and sp.T_P_source is None
    assert any("no pose before the exposure" in r for r in sp.reasons)


def test_the_window_ends_at_the_exposure_and_latency_is_applied_once_by_the_source(states, cfg):
    feed(states, cfg.markers.carm, 9.0, 10.5, lambda t: pose(0 if t < 9.91 else 5.0, 0, 1000))
    feed(states, cfg.markers.patient, 9.0, 10.5, lambda t: pose(0, 0, 900))
    sp = shot_poses(states, 9.9, cfg)                   # window 9.7 .. 9.9: before the jump
    assert not sp.moved and abs(sp.T_S_C.t[0]) < 1e-9
    assert shot_poses(states, 10.0, cfg).moved          # window 9.8 .. 10.0: the jump inside
    # xray.latency_s is the DICOM source's business (exposure = first sight - latency):
    # shot_poses takes t_exposure as given, whatever the setting
    late = dataclasses.replace(cfg, xray=dataclasses.replace(cfg.xray, latency_s=0.3))
    assert shot_poses(states, 10.0, late).moved
