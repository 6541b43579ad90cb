"""The demo's registration from the reference frame in the phantom CT: the frame where it was
drawn, out of the bone and of the standard views; ``registration.state: markers`` registering
it when the CT loads, journaled, and refusing a CT without the frame (unknown, with why)."""

import dataclasses
import hashlib
import json

import numpy as np
import pytest

from engine.calibration.marker_ct import PATIENT_MARKER
from engine.config import Registration
from engine.ct.phantom import FRAME_PIN_LENGTH_MM, REFERENCE_FRAME_POSE, build_phantom, view_direction, view_target
from engine.ct.phantom_build import assemble
from engine.ct.source import LoadedCT
from engine.ct.volume import Volume
from engine.geometry import pose_distance, project
from engine.marker_registration import BUILT_IN, register_loaded_ct


@pytest.fixture(scope="module")
def phantom2():
    return build_phantom(2.0)


def _markers_cfg(cfg, **reg):
    return dataclasses.replace(cfg, registration=Registration(state="markers", **reg))


@pytest.mark.parametrize("voxel, tol_mm", [(2.0, 0.1), (4.0, 0.3)])
def test_the_phantom_frame_registers_to_the_pose_it_was_drawn_at(cfg, voxel, tol_mm, phantom2):
    vol = phantom2[0] if voxel == 2.0 else build_phantom(voxel)[0]
    reg = register_loaded_ct(_markers_cfg(cfg), vol)
    assert reg.known and reg.method == "markers"
    mm, deg = pose_distance(reg.T_P_Pre, REFERENCE_FRAME_POSE.inverse())   # the pose it was drawn at
    assert mm < tol_mm and deg < 0.1
    d = reg.details
    assert d["fre_mm"] < tol_mm and sorted(s["marker_index"] for s in d["spheres"]) == [0, 1, 2, 3]
    assert d["marker"] == BUILT_IN
    assert d["marker_sha256"] == hashlib.sha256(json.dumps(PATIENT_MARKER, sort_keys=True).encode()).hexdigest()
    assert vol.meta["reference_frame"]["T_Pre_P"] == REFERENCE_FRAME_POSE.to_list()


def test_the_frame_is_no_bone_of_the_pelvis(phantom2):
    """In the assessment's bone mask (HU >= 150, components, closing) the pelvis is the same
    with and without the frame: its pin stops short of the bone."""
    from engine.assessment.mask import MaskParams, bone_mask

    vol = phantom2[0]
    hu, aff = assemble(2.0)
    a, b = bone_mask(vol, MaskParams(), 5.0), bone_mask(Volume(hu, aff), MaskParams(), 5.0)
    assert a.offset == b.offset and np.array_equal(a.mask, b.mask)
    frame = vol.hu != hu
    assert frame.sum() > 500 and not (hu[frame] >= 150).any()               # drawn in soft tissue and air


def _frame_points():
    sph = REFERENCE_FRAME_POSE @ np.asarray(PATIENT_MARKER["spheres_mm"], float)
    hub, normal = sph.mean(axis=0), REFERENCE_FRAME_POSE.apply_vector([1.0, 0.0, 0.0])
    dirs = np.random.default_rng(0).standard_normal((60, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    pts = [c + PATIENT_MARKER["sphere_diameter_mm"] / 2 * dirs for c in sph]
    pts += [np.linspace(hub, c, 12) for c in sph] + [np.linspace(hub, hub - FRAME_PIN_LENGTH_MM * normal, 30)]
    return np.vstack(pts)


def test_the_frame_stays_off_the_centre_of_the_standard_views(cfg, phantom2):
    """Aimed as the autopilot aims (``SimOR.aim_carm``), every point of the frame projects at
    least 0.35 of the field of view's radius from the image centre in the AP, inlet and both
    teardrop views (where the S2AI anatomy is)."""
    from engine.tracking.sim_or import SimOR
    from engine.xray.sim_carm import true_T_pre_source

    vol, plans = phantom2
    sim = SimOR(cfg, clock=lambda: 0.0, ct_center_pre=vol.center_lps(), T_P_Pre_true=REFERENCE_FRAME_POSE.inverse())
    n = 384
    K, r_fov = cfg.carm.K(n), cfg.carm.fov_diameter_mm / 2 / (cfg.carm.detector_mm / n)
    pts = _frame_points()
    for view, side in (("ap", None), ("inlet", None), ("teardrop", "left"), ("teardrop", "right")):
        if view == "teardrop":
            e, t = np.asarray(plans[side]["entry"]), np.asarray(plans[side]["target"])
            d, through = (e - t) / np.linalg.norm(e - t), (e + t) / 2
        else:
            d, through = view_direction(view), view_target(view)
        sim.aim_carm(d, through)
        uv, _ = project(K, true_T_pre_source(sim), pts)
        closest = np.linalg.norm(uv - K[:2, 2], axis=1).min() / r_fov
        assert closest > 0.35, (view, side, closest)


def test_the_ap_view_stays_mirror_symmetric_with_the_frame(cfg, phantom2):
    """The AP criterion measures mirror symmetry; the frame at the edge of the view costs
    < 0.02 of its 0.05 budget (its default_frame_pose, further medial, costs more)."""
    from engine.autopilot.criteria import AP_MAX_ASYMMETRY, mirror_asymmetry
    from engine.drr import DisplaySettings, Projector, View, to_display
    from engine.geometry import look_at

    vol = phantom2[0]
    d, t = view_direction("ap"), view_target("ap")
    T = look_at(t - 600.0 * d, t, up_hint=[0.0, 0.0, 1.0])
    K = cfg.carm.K(128)
    with Projector(vol, backend="cpu", threads=cfg.threads.numba, mode="poly", step_mm=2.0) as pr:
        img = to_display(pr.render(View.create(K, 128, 128, T)).raw, DisplaySettings(bone_dark=True))
    assert mirror_asymmetry(img) < 0.02 < AP_MAX_ASYMMETRY


def test_a_marker_file_and_the_refusals(cfg, tmp_path, phantom2):
    vol = phantom2[0]
    f = tmp_path / "frame.json"
    f.write_text(json.dumps(PATIENT_MARKER))
    c = dataclasses.replace(_markers_cfg(cfg, marker_file=str(f)), base_dir=str(tmp_path))
    reg = register_loaded_ct(c, vol)
    assert reg.known and reg.details["marker"] == str(f)
    assert reg.details["marker_sha256"] == hashlib.sha256(f.read_bytes()).hexdigest()
    hu, aff = assemble(2.0)                                   # the same anatomy, no frame: unknown, why
    bare = register_loaded_ct(_markers_cfg(cfg), Volume(hu, aff))
    assert not bare.known and "sphere(s) of the frame found" in bare.details["error"]
    f.write_text(json.dumps({"spheres_mm": [[0, 0, 0], [50, 0, 0], [0, 50, 0], [50, 50, 0]],
                             "sphere_diameter_mm": 11.5}))      # a square: its order cannot be told
    sym = register_loaded_ct(c, vol)
    assert not sym.known and "symmetric" in sym.details["error"]
    f.write_text("{")
    assert "not valid JSON" in register_loaded_ct(c, vol).details["error"]
