"""2D/3D registration from X-rays: known poses recovered, wrong shots refused, progress and
cancel. Shots come from an independent ray-sum (``bench/xreg_scene.py``: scipy
``map_coordinates``, beam hardening, scatter, Poisson noise, gain and offset, circular field
of view), never from the DRR kernel the registration uses."""

import importlib.util
import threading
from pathlib import Path

import numpy as np
import pytest

from engine.config import parse_config
from engine.geometry import RigidTransform, pose_distance
from engine.registration_xray import (Progress, RegistrationCancelled, XrayShot, checkerboard,
                                      drr_for_shot, edge_overlay, register_xray)
from engine.registration_xray.overlay import shot_line_integrals
from engine.registration_xray.pose import anatomy_centre, target_error_mm, target_points

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("xreg_scene", ROOT / "bench" / "xreg_scene.py")
xs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(xs)

PX = 128
# a lighter schedule than the default, for a 2 mm CT and 128-pixel shots
FAST = {"levels": [{"size_px": 64, "step_mm": 4.0, "optimiser": "cmaes", "sigma": 6.0, "max_evals": 500},
                   {"size_px": 96, "step_mm": 3.0, "optimiser": "powell", "sigma": 0.5, "max_evals": 120}],
        "check_evals": 40}


def fast_cfg(**over):
    return parse_config({"registration_xray": {**FAST, **over}}).registration_xray


def register(*args, **kw):
    # one thread: on a shared 2-core machine a second numba thread mostly waits its turn
    return register_xray(*args, threads=1, **kw)


@pytest.fixture(scope="module")
def scene():
    """The phantom at 2 mm, its bone centre, an AP and a 25° inlet shot (128 px)."""
    vol = xs.phantom_ct(2.0)
    centre = anatomy_centre(vol)
    rng = np.random.default_rng(7)
    views = {"ap": xs.view_pose(centre, 0.0), "inlet": xs.view_pose(centre, 25.0)}
    shots = [XrayShot(n, img, K, T) for n, (img, K, T)
             in xs.make_shots(vol, views, PX, rng, step_mm=1.0).items()]
    return vol, centre, shots


def _start(centre, t, r):
    return xs.perturb(xs.T_P_PRE_TRUE, centre, np.asarray(t, float), np.asarray(r, float))


def test_two_shots_recover_the_pose_from_12_mm_and_9_degrees_off(scene):
    vol, centre, shots = scene
    start = _start(centre, [7.0, -6.0, 8.0], [-5.0, 6.0, 4.5])     # |t| 12.2 mm, 9.0°
    pts = target_points(centre)                                    # 40-70 mm from the centre
    assert target_error_mm(start, xs.T_P_PRE_TRUE, pts) > 10.0
    seen = []
    res = register(vol, shots, start, fast_cfg(), progress=seen.append)
    err = target_error_mm(res.T_P_Pre, xs.T_P_PRE_TRUE, pts)
    _, rot = pose_distance(res.T_P_Pre, xs.T_P_PRE_TRUE)
    assert err < 1.0 and rot < 0.5, (err, rot, res.reasons)
    assert res.accepted and res.reasons == ()
    assert [s.name for s in res.shots] == ["ap", "inlet"]
    assert all(s.similarity > 0.9 and s.disagreement_mm < 1.0 for s in res.shots)
    assert res.moved_mm == pytest.approx(target_error_mm(start, res.T_P_Pre, pts))
    assert res.seconds > 0 and res.evaluations > 100
    # while the shots are checked one by one, progress shows the joint result, not a side search
    checks = [p for p in seen if p.stage.startswith("checking shot")]
    assert [p.stage.split()[2] for p in checks] == ["ap", "inlet"]
    assert all(np.allclose(p.T_P_Pre.matrix, res.T_P_Pre.matrix) for p in checks)

    # the DRR at the result, in the shot's geometry, matches the shot (the start's does not)
    from engine.drr.projector import Projector

    with Projector(vol, backend="cpu", threads=1, mode="mono") as proj:
        drr = drr_for_shot(proj, shots[0], res.T_P_Pre, max_px=64)
        off = drr_for_shot(proj, shots[0], start, max_px=64)
    assert drr.raw.shape == (64, 64) and drr.view.width == 64
    L, fov = shot_line_integrals(shots[0], 64, 64)

    def ncc(img):
        return np.corrcoef(img.raw[fov], L[fov])[0, 1]
    assert ncc(drr) > 0.9 and ncc(drr) > ncc(off) + 0.1, (ncc(drr), ncc(off))
    assert edge_overlay(drr.raw).any()
    board = checkerboard(shots[0], drr, tiles=4)
    assert board.shape == (64, 64) and board[~fov].max() == 0.0


def test_a_single_shot_of_another_region_is_refused(scene):
    """The shot shows the phantom 70 mm further caudal than its T_P_source says: nothing
    within the search range matches, and the result must say so."""
    vol, centre, shots = scene
    rng = np.random.default_rng(3)
    K = xs.carm_K(PX)
    seen = xs.view_pose(centre + np.array([0.0, 0.0, -70.0]), 0.0)
    img = xs.detector_image(xs.raysum(xs.mu_volume(vol), vol.affine, K, PX, PX, seen, 1.0), rng)
    claimed = xs.T_P_PRE_TRUE @ xs.view_pose(centre, 0.0)
    res = register(vol, [XrayShot("01", img, K, claimed)], xs.T_P_PRE_TRUE, fast_cfg())
    assert not res.accepted
    assert any("similarity" in r and "01" in r for r in res.reasons), res.reasons
    assert any(r.startswith("one shot: the depth along the beam") for r in res.reasons)
    assert res.shots[0].similarity < 0.8 and res.shots[0].disagreement_mm is None


@pytest.mark.skipif(not (xs.MEAN_PELVIS / "pelvis_mean.stl").is_file(),
                    reason="the mean pelvis (shared/data/pelvis) is not beside this checkout")
def test_a_shot_of_another_pelvis_is_refused(scene):
    """A shot of the real mean pelvis (another patient, as it were) against the phantom CT."""
    vol, centre, shots = scene
    other = xs.pelvis_ct(2.0)
    K = xs.carm_K(PX)
    T_pre_source = xs.view_pose(anatomy_centre(other), 0.0)
    img = xs.detector_image(xs.raysum(xs.mu_volume(other), other.affine, K, PX, PX, T_pre_source, 1.0),
                            np.random.default_rng(5))
    claimed = xs.T_P_PRE_TRUE @ xs.view_pose(centre, 0.0)
    res = register(vol, [XrayShot("01", img, K, claimed)], xs.T_P_PRE_TRUE, fast_cfg())
    assert not res.accepted and res.shots[0].similarity < 0.8
    assert any("similarity" in r for r in res.reasons), res.reasons


def test_two_shots_whose_poses_disagree_are_refused(scene):
    """The inlet shot's T_P_source is 10 mm off sideways (a marker bumped between shots):
    no single T_P_Pre fits both, and registering each alone says which moves."""
    vol, centre, shots = scene
    ap, inlet = shots
    bumped = RigidTransform.from_translation([10.0, 0.0, 0.0]) @ inlet.T_P_source
    bad = XrayShot("inlet", inlet.image, inlet.K, bumped)
    start = _start(centre, [3.0, 2.0, -2.0], [2.0, -1.0, 1.0])
    res = register(vol, [ap, bad], start, fast_cfg())
    assert not res.accepted
    assert any("disagrees" in r for r in res.reasons), res.reasons
    assert max(s.disagreement_mm for s in res.shots) > 2.0


def test_beams_too_close_together_are_refused(scene):
    vol, centre, shots = scene
    res = register(vol, [shots[0], shots[0]], xs.T_P_PRE_TRUE,
                        fast_cfg(check_evals=0, levels=[FAST["levels"][0] | {"max_evals": 24}]))
    assert any("beams span 0.0°" in r for r in res.reasons), res.reasons


def test_progress_is_reported_and_cancel_stops_within_an_evaluation(scene):
    vol, centre, shots = scene
    seen: list[Progress] = []
    stop = threading.Event()

    def progress(p):
        seen.append(p)
        if p.evaluations >= 40:
            stop.set()

    ticks = iter(np.arange(0.0, 1e6, 0.05))        # an injected clock: 50 ms per reading
    with pytest.raises(RegistrationCancelled):
        register(vol, shots, xs.T_P_PRE_TRUE, fast_cfg(), progress=progress,
                      cancel=stop.is_set, clock=lambda: float(next(ticks)))
    assert seen and seen[-1].evaluations <= 41
    assert all(0.0 <= p.fraction <= 1.0 for p in seen)
    assert [p.fraction for p in seen] == sorted(p.fraction for p in seen)
    assert seen[0].stage.startswith("level 1/2") and -1.0 <= seen[-1].similarity <= 1.0
