"""Where "Register from X-rays" starts and which shots it uses: the coarse start from the
standard views recovers a known pose (exact rays: exactly; a misplaced isocentre: as an
independent least-squares solver says), the start's order of preference, the shot rules;
the review images (edges on a known step, the display transform applied alike)."""

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from engine.geometry import GeometryError, RigidTransform, pose_distance
from engine.xray_registration_start import choose_shots
from engine.registration_state import RegistrationInfo
from engine.views import view_direction
from engine.xray_registration_start import ALONG_MM, ACROSS_MM, ViewRay, best_start, coarse_start

ISO = 600.0
T_TRUE = RigidTransform.from_rt(Rotation.from_rotvec([0.3, -1.2, 0.5]).as_matrix(), [-135.0, -58.0, 46.0])
CENTRES = {"ap": np.array([0.0, 10.0, -20.0]), "inlet": np.array([0.0, 30.0, 15.0])}


def source_on(d_P, iso_P, roll_deg=0.0) -> RigidTransform:
    """A source pose on the patient marker whose principal ray runs along ``d_P`` with the
    isocentre ``ISO`` mm ahead at ``iso_P`` (x, y any orthonormal pair, rolled)."""
    z = np.asarray(d_P, float) / np.linalg.norm(d_P)
    x = np.cross([0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = Rotation.from_rotvec(np.radians(roll_deg) * z).as_matrix() @ np.column_stack([x, np.cross(z, x), z])
    return RigidTransform.from_rt(R, np.asarray(iso_P, float) - ISO * z)


def rays(T=T_TRUE, shift=None):
    """Exact AP and inlet rays of the true pose (``shift``: view -> mm added to its isocentre, P)."""
    out = []
    for v in ("ap", "inlet"):
        d = view_direction(v, inlet_tilt_deg=22.5)
        iso = T @ CENTRES[v] + (np.zeros(3) if shift is None else np.asarray(shift.get(v, np.zeros(3))))
        out.append(ViewRay(f"s-{v}", v, source_on(T.apply_vector(d), iso, roll_deg=17.0), d, CENTRES[v]))
    return out


def test_exact_standard_views_give_the_pose_exactly():
    T = coarse_start(rays(), ISO)
    mm, deg = pose_distance(T, T_TRUE)
    assert mm < 1e-6 and deg < 1e-6


def test_a_misplaced_isocentre_gives_the_weighted_least_squares_answer():
    shift = {"ap": T_TRUE.apply_vector([4.0, 0.0, 0.0]) + 25.0 * T_TRUE.apply_vector(view_direction("ap"))}
    rs = rays(shift=shift)
    T = coarse_start(rs, ISO)
    assert pose_distance(T, T_TRUE)[1] < 1e-6            # the rays are exact: so is the rotation

    def resid(t):                                         # the objective, solved independently
        out = []
        for r in rs:
            d = r.T_P_source.R[:, 2]
            e = T_TRUE.R @ r.centre_pre + t - (r.T_P_source.t + ISO * d)
            along = (e @ d) * d
            out += list((e - along) / ACROSS_MM) + list(along / ALONG_MM)
        return out

    t = least_squares(resid, np.zeros(3)).x
    assert np.allclose(T.t, t, atol=1e-6)
    err = np.linalg.norm(T.t - T_TRUE.t)
    assert 2.0 < err < 26.0          # 25 mm along the AP beam and 4 across: mostly resolved by the inlet's ray


def test_parallel_rays_or_one_shot_give_no_coarse_start():
    r = rays()
    with pytest.raises(GeometryError):
        coarse_start(r[:1], ISO)
    same = [r[0], ViewRay("x", "inlet", r[0].T_P_source, r[1].direction_pre, r[1].centre_pre)]
    with pytest.raises(GeometryError, match="span"):
        coarse_start(same, ISO)


def test_the_start_prefers_the_registration_in_use_then_the_session_then_the_views():
    known = RegistrationInfo(T_TRUE, "markers", {}, 1)
    unknown = RegistrationInfo(None, "none", {}, 0)
    other = RigidTransform.from_translation([1.0, 2.0, 3.0])
    s = best_start(known, [{"T_P_Pre": other.matrix.tolist(), "method": "xray"}], rays(), ISO)
    assert s.method == "current" and s.T_P_Pre is T_TRUE and "markers" in s.text
    recorded = [{"T_P_Pre": other.matrix.tolist(), "method": "xray"}, {"T_P_Pre": None, "method": "markers"}]
    s = best_start(unknown, recorded, rays(), ISO)
    assert s.method == "session" and np.allclose(s.T_P_Pre.matrix, other.matrix)
    s = best_start(unknown, [{"T_P_Pre": None, "method": "markers"}], rays(), ISO)
    assert s.method == "standard views" and pose_distance(s.T_P_Pre, T_TRUE)[0] < 1e-6
    assert s.facts["views"] == {"s-ap": "ap", "s-inlet": "inlet"}


def shot(sid, view, angle_deg=0.0, purpose="hunting", ok=True, anchored=True):
    """A ShotEvent stand-in whose beam is tilted ``angle_deg`` about x."""
    T = RigidTransform.from_rt(Rotation.from_rotvec([np.radians(angle_deg), 0, 0]).as_matrix(), [0, 0, 0])
    return SimpleNamespace(shot_id=sid, view=view, purpose=purpose, overlay_ok=ok,
                           T_P_source=T.matrix if anchored else None)


def test_the_shots_an_ap_and_an_inlet_else_two_far_enough_apart():
    shots = {s.shot_id: s for s in (shot("1", "ap"), shot("2", "inlet", 22.0), shot("3", "teardrop", 35.0),
                                    shot("4", "ap", 3.0, ok=False), shot("5", "teardrop", 9.0),
                                    shot("6", "inlet", 21.0, purpose="verification"))}
    chosen, why = choose_shots("left", {"left": {"ap": "1", "inlet": "2"}, "right": {}}, shots)
    assert [s.shot_id for s in chosen] == ["1", "2"] and why == ""
    chosen, why = choose_shots("left", {"left": {"ap": "1"}, "right": {}}, shots)
    assert chosen == [] and "accept an AP and an inlet" in why
    chosen, _ = choose_shots("right", {"left": {"ap": "1"}, "right": {"teardrop": "3"}}, shots)
    assert sorted(s.shot_id for s in chosen) == ["1", "3"]                 # 35° apart: enough
    chosen, why = choose_shots("right", {"left": {"ap": "1"}, "right": {"teardrop": "5"}}, shots)
    assert chosen == [] and "span only 9°" in why
    chosen, why = choose_shots("left", {"left": {"ap": "4", "inlet": "2"}, "right": {}}, shots)
    assert chosen == [] and "flagged or not anchored (retake them): ap 4" in why
    chosen, why = choose_shots("left", {"left": {"ap": "1", "inlet": "6"}, "right": {}}, shots)
    assert chosen == []                                   # a verification shot holds the K-wire: not used


def test_review_edges_lie_on_a_step_and_the_display_transform_applies_alike():
    from engine.config import ImageTransform
    from engine.xray_registration_review import _scaled_display, drr_edges

    raw = np.zeros((128, 128))
    raw[:, 64:] = 5.0
    yy, xx = np.mgrid[0:128, 0:128]
    valid = (yy - 63.5) ** 2 + (xx - 63.5) ** 2 < 60 ** 2
    e = drr_edges(raw, valid)
    cols = np.nonzero(e.any(axis=0))[0]
    assert e.sum() > 50 and cols.min() >= 61 and cols.max() <= 66          # on the step, nowhere else
    tf = _scaled_display(ImageTransform(crop=(100, 40, 600, 700)), 0.5)
    assert tf.crop == (50, 20, 300, 350)
