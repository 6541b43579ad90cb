"""Safe screw diameter: analytic bone tubes, the bone mask's steps, sampling, entry search, cache.

The test CTs are made here: a capped cylinder of bone (2 mm cortex at 1400 HU over 300 HU
cancellous) in soft tissue (40 HU), its voxels given their partial volume (a linear ramp
one voxel wide across the surface, as a CT's voxel averages what it covers) or, for the
"hard" variant, bone where the voxel centre is. A screw inside it has an analytic answer:
the distance from an axis point at distance rho from the tube's axis to the wall's inner
face is R - 2 - rho.
"""

import json
import os

import numpy as np
import pytest
from scipy import ndimage as ndi

from engine.assessment import (AssessmentError, Assessor, MaskParams, achieved_diameters,
                               bone_mask, build_distance_map, load_or_build)
from engine.assessment.cache import cache_path
from engine.assessment.mask import close_mm, fill_holes_3d, fill_holes_per_slice
from engine.ct.volume import Volume

R = 6.0                                          # tube radius: core radius 4, answer 8 mm
AXIS = np.array([0.15, 0.1, 1.0]) / np.linalg.norm([0.15, 0.1, 1.0])   # ~10 deg off the grid
HALF = 50.0                                      # tube from t = -50 to +50 mm along AXIS


def perpendicular(a):
    u = np.cross(a, [1.0, 0.0, 0.0])
    return u / np.linalg.norm(u)


def tube_ct(spacing=(0.5, 0.5, 0.5), hard=False, radius=R) -> Volume:
    """The capped bone tube centred at the origin along AXIS (LPS mm)."""
    sp = np.asarray(spacing, float)
    half = np.array([20.0, 20.0, 57.0])
    shape = tuple(int(v) for v in np.ceil(2 * half / sp) + 1)
    org = -(np.array(shape) - 1) * sp / 2
    g = [org[a] + sp[a] * np.arange(shape[a]) for a in range(3)]
    X, Y, Z = np.meshgrid(*g, indexing="ij")
    t = X * AXIS[0] + Y * AXIS[1] + Z * AXIS[2]
    radial = np.stack([X - t * AXIS[0], Y - t * AXIS[1], Z - t * AXIS[2]])
    rho = np.linalg.norm(radial, axis=0)
    side, cap = rho - radius, np.abs(t) - HALF
    sdf = np.maximum(side, cap)                                 # > 0 outside the bone
    if hard:
        frac = (sdf <= 0).astype(np.float32)
    else:
        # the voxel's extent along the surface normal (radial, or the axis at the caps)
        u = radial / np.maximum(rho, 1e-9)
        k = sum((u[a] / sp[a]) ** 2 for a in range(3))
        h_side = 1.0 / np.sqrt(np.where(k > 0, k, 1.0 / sp.min() ** 2))
        h_cap = 1.0 / np.sqrt(sum((AXIS[a] / sp[a]) ** 2 for a in range(3)))
        frac = np.clip(0.5 - sdf / np.where(cap > side, h_cap, h_side), 0.0, 1.0)
    bone = np.where(sdf > -2.0, 1400.0, 300.0)
    hu = (40.0 + frac * (bone - 40.0)).astype(np.float32)
    aff = np.diag([*sp, 1.0])
    aff[:3, 3] = org
    return Volume(hu, aff)


@pytest.fixture(scope="module")
def tube():
    vol = tube_ct()
    return vol, Assessor(build_distance_map(vol, MaskParams(), threads=2))


def test_centred_axis_gives_twice_the_core_radius(tube):
    _, a = tube
    entry = -HALF * AXIS                          # on the cap, on the tube's axis
    res = a.assess(entry, entry + AXIS).results
    assert [r.length_mm for r in res] == [60.0, 90.0]
    for r in res:
        assert abs(r.max_safe_diameter_mm - 2 * (R - 2)) <= 0.5, r
        assert not r.breach and not r.beyond_ct
        assert 20.0 <= r.narrowest_at_mm <= r.length_mm


def test_off_centre_parallel_axis(tube):
    _, a = tube
    e = 1.5
    entry = -HALF * AXIS + e * perpendicular(AXIS)
    for r in a.assess(entry, entry + AXIS).results:
        assert abs(r.max_safe_diameter_mm - 2 * (R - 2 - e)) <= 0.5, r


def test_tilted_axis_narrowest_at_the_far_end_or_the_start(tube):
    """An axis crossing the tube's axis at s = 50 at 3 deg: rho(s) = |s - 50| sin 3 deg, so the
    90 mm screw is narrowest at its tip and the 60 mm one at s = 20."""
    _, a = tube
    th = np.radians(3.0)
    m = np.cos(th) * AXIS + np.sin(th) * perpendicular(AXIS)
    entry = -50.0 * m
    r60, r90 = a.assess(entry, entry + m).results
    assert abs(r90.max_safe_diameter_mm - 2 * (R - 2 - 40 * np.sin(th))) <= 0.5
    assert abs(r60.max_safe_diameter_mm - 2 * (R - 2 - 30 * np.sin(th))) <= 0.5
    assert r90.narrowest_at_mm == pytest.approx(90.0, abs=1.0)   # the tip is sampled
    assert r60.narrowest_at_mm == pytest.approx(20.0, abs=1.0)   # the first 20 mm are not


def test_axis_through_the_wall_is_a_breach(tube):
    _, a = tube
    entry = -HALF * AXIS
    out = entry + 90 * (np.cos(0.2) * AXIS + np.sin(0.2) * perpendicular(AXIS))
    r60, r90 = a.assess(entry, out).results
    assert r90.breach and r90.max_safe_diameter_mm == 0.0 and r90.min_clearance_mm < 0


def test_hard_edged_tube_errs_on_the_safe_side():
    """Bone exactly where voxel centres are: the surface, put half a voxel beyond the last bone
    voxel, costs at most one voxel of diameter and never overstates it."""
    a = Assessor(build_distance_map(tube_ct(hard=True), MaskParams(), threads=1))
    entry = -HALF * AXIS
    for r in a.assess(entry, entry + AXIS).results:
        assert 2 * (R - 2) - 0.55 <= r.max_safe_diameter_mm <= 2 * (R - 2) + 0.05


def test_anisotropic_voxels():
    a = Assessor(build_distance_map(tube_ct(spacing=(0.5, 0.6, 1.25)), MaskParams(), threads=2))
    entry = -HALF * AXIS
    for r in a.assess(entry, entry + AXIS).results:
        assert abs(r.max_safe_diameter_mm - 2 * (R - 2)) <= 0.5, r
    e = 1.5
    entry = entry + e * perpendicular(AXIS)
    for r in a.assess(entry, entry + AXIS).results:
        assert abs(r.max_safe_diameter_mm - 2 * (R - 2 - e)) <= 0.5, r


def test_sampling_is_trilinear_near_the_surface_and_sub_voxel_deep_inside(tube):
    vol, a = tube
    dm = a.dmap
    rng = np.random.default_rng(1)
    n = 2000
    t, ang = rng.uniform(-40, 40, n), rng.uniform(0, 2 * np.pi, n)
    u = perpendicular(AXIS)
    v = np.cross(AXIS, u)
    to_crop = np.linalg.inv(dm.affine)[:3]

    def points(rho):
        return t[:, None] * AXIS + (rho * np.cos(ang))[:, None] * u + (rho * np.sin(ang))[:, None] * v

    def trilinear(p):      # scipy's interpolation of the same map
        ijk = to_crop @ np.c_[p, np.ones(len(p))].T
        return ndi.map_coordinates(dm.sd.astype(np.float64), ijk, order=1) - a.cortex_mm

    # R + 0.6: every 8-voxel cell there has a voxel outside the bone: plain trilinear
    p = points(np.full(n, R + 0.6))
    assert np.allclose(a.wall_distance(p), trilinear(p), atol=1e-5)
    # deep inside: within half a voxel of the analytic distance, and on the ridge (the
    # tube's axis) far better than trilinear interpolation, which cuts the peak
    rho = rng.uniform(0, 3.5, n)
    p = points(rho)
    err = a.wall_distance(p) - (R - 2 - rho)
    assert np.abs(err).max() <= 0.25
    ridge = rho < 0.5
    assert err[ridge].min() > -0.1 and (trilinear(p) - (R - 2 - rho))[ridge].min() < -0.2


def test_entry_search_from_outside_and_from_inside(tube):
    _, a = tube
    u = perpendicular(AXIS)
    hit = a.find_entry(30.0 * u, -u)                  # 30 mm off the axis, aimed at it
    assert abs(np.linalg.norm(hit) - R) < 0.3 and hit @ u > 0
    back = a.find_entry(10.0 * AXIS, -AXIS)           # tip inside: where its axis entered
    assert np.allclose(back, HALF * AXIS, atol=0.3)   # the far cap, behind a tip facing -AXIS
    assert a.find_entry(30.0 * u, u) is None          # looking away: no bone within reach


def test_achieved_trajectory_from_the_tip(tube):
    _, a = tube
    tip = -20.0 * AXIS                                # drilled 30 mm in from the -50 cap
    got = achieved_diameters(a, tip, AXIS)
    assert set(got) == {"60", "90"}
    assert all(abs(d - 2 * (R - 2)) <= 0.5 for d in got.values())
    live = a.assess_from_tip(tip, AXIS)
    assert np.allclose(live.entry, -HALF * AXIS, atol=0.3)


def test_bad_trajectories_are_refused(tube):
    _, a = tube
    with pytest.raises(AssessmentError, match="same point"):
        a.assess((1, 2, 3), (1, 2, 3))
    with pytest.raises(AssessmentError, match="finite"):
        a.assess((np.nan, 2, 3), (1, 2, 3))
    with pytest.raises(AssessmentError, match="3 numbers"):
        a.assess((1, 2), (1, 2, 3))
    with pytest.raises(AssessmentError, match="direction must not be zero"):
        a.assess_from_tip((1, 2, 3), (0, 0, 0))
    with pytest.raises(AssessmentError, match="exceed"):
        a.assess((0, 0, 0), (0, 0, 1), lengths=(15.0,))
    far = -(a.dmap.band_mm + a.cortex_mm)           # NaN and infinite points read as outside
    assert (a.wall_distance([[np.nan, 0, 0], [np.inf, 0, 0], [0, -np.inf, 0]]) == far).all()


def test_beyond_the_ct_counts_as_no_bone(tube):
    _, a = tube
    entry = -HALF * AXIS
    r = a.assess(entry, entry + AXIS, lengths=(200.0,)).results[0]
    assert r.beyond_ct and r.breach


# --- the mask's steps ------------------------------------------------------------------

def _blocks(gap_mm, spacing, axis=2):
    """Two bone blocks 20 mm long separated by a gap of ``gap_mm`` along ``axis``."""
    sp = np.asarray(spacing, float)
    n = np.round(np.array([30.0, 30.0, 30.0]) / sp).astype(int)
    n[axis] = int(round((40.0 + gap_mm) / sp[axis])) + 10
    m = np.zeros(n, bool)
    sl = [slice(int(5 / sp[a]), n[a] - int(5 / sp[a])) for a in range(3)]
    g0, g1 = int(round(20.0 / sp[axis])) + 5, int(round((20.0 + gap_mm) / sp[axis])) + 5
    lo, hi = list(sl), list(sl)
    lo[axis], hi[axis] = slice(5, g0), slice(g1, n[axis] - 5)
    m[tuple(lo)] = m[tuple(hi)] = True
    return m


@pytest.mark.parametrize("spacing", [(0.5, 0.5, 0.5), (0.7, 0.7, 1.5)])
def test_closing_shuts_a_joint_gap_in_mm(spacing):
    for gap, joined in ((1.5, True), (3.0, True), (6.0, False)):
        m = _blocks(gap, spacing)
        closed = close_mm(m, 2.0, spacing)           # ball of 2 mm: gaps < 4 mm shut
        assert (ndi.label(closed)[1] == 1) is joined, (gap, spacing)
        assert (closed | ~m).all()                    # a closing never removes bone


def test_holes_filled_in_3d_and_small_ones_per_slice():
    m = np.zeros((40, 40, 40), bool)
    m[5:35, 5:35, 5:35] = True
    m[15:20, 15:20, 15:20] = False                    # an enclosed cavity (low-HU marrow)
    m[10:12, 10:12, :] = False                        # a thin channel through: open in 3D
    m[22:30, 22:30, :] = False                        # a canal, 64 mm^2 per slice: stays open
    f = fill_holes_3d(m)
    assert f[15:20, 15:20, 15:20].all() and not f[10:12, 10:12, 20].any()
    s = fill_holes_per_slice(f, 2, 25.0, 1.0)
    assert s[10:12, 10:12, 5:35].all()                # 4 mm^2 per slice: filled
    assert not s[22:30, 22:30, 20].any()              # the canal stays open
    assert not s[10:12, 10:12, 0].any()               # outside the bone slices nothing to fill


def test_mask_keeps_large_components_and_crops():
    vol = tube_ct(spacing=(1.0, 1.0, 1.0))
    hu = vol.hu.copy()
    hu[2:5, 2:5, 2:5] = 1000.0                        # a calcification far from the tube
    bm = bone_mask(Volume(hu, vol.affine), MaskParams(), margin_mm=5.0)
    assert bm.components == 1
    full = np.zeros(vol.shape, bool)
    full[tuple(slice(o, o + n) for o, n in zip(bm.offset, bm.mask.shape))] = bm.mask
    assert not full[2:5, 2:5, 2:5].any() and full[tuple(np.array(vol.shape) // 2)]


def test_no_bone_is_one_clear_error():
    vol = Volume(np.full((20, 20, 20), 40.0, np.float32), np.eye(4))
    with pytest.raises(AssessmentError, match="no bone"):
        build_distance_map(vol, MaskParams())


# --- the cache -----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def small():
    return tube_ct(spacing=(1.0, 1.0, 1.0))


def test_cache_builds_once_then_loads_the_same_map(small, tmp_path, cfg):
    p = MaskParams()
    d1, cached1 = load_or_build(small, p, tmp_path, threads=1)
    d2, cached2 = load_or_build(small, p, tmp_path, threads=1, ct_hash=small.content_hash())
    assert (cached1, cached2) == (False, True)
    assert Assessor.for_volume(small, cfg.assessment, tmp_path, threads=1).dmap.key == d1.key
    assert np.array_equal(d1.sd, d2.sd) and np.array_equal(d1.feat, d2.feat)
    assert np.allclose(d1.affine, d2.affine) and d1.offset == d2.offset
    (f,) = tmp_path.iterdir()
    assert f.stat().st_mode & 0o777 == 0o600
    d3, cached3 = load_or_build(small, MaskParams(closing_mm=3.0), tmp_path, threads=1)
    assert not cached3 and len(list(tmp_path.iterdir())) == 2    # other settings, other file


def test_corrupt_or_mismatched_cache_is_rebuilt_never_trusted(small, tmp_path):
    p = MaskParams()
    good, _ = load_or_build(small, p, tmp_path, threads=1)
    (path,) = tmp_path.iterdir()
    raw = path.read_bytes()
    mid = len(raw) // 2
    for bad in (raw[: len(raw) // 3],                                    # truncated
                raw[:mid] + bytes([raw[mid] ^ 0xFF]) + raw[mid + 1:],    # one flipped byte
                b"not a zip at all"):
        path.write_bytes(bad)
        d, cached = load_or_build(small, p, tmp_path, threads=1)
        assert not cached and np.array_equal(d.sd, good.sd)
        assert load_or_build(small, p, tmp_path, threads=1)[1]           # replaced by a good one
    # a whole file whose key is another CT's, or whose distances were tampered with
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    key = json.loads(str(arrays["key"]))
    for change in ({"key": json.dumps({**key, "ct_sha256": "0" * 64}, sort_keys=True)},
                   {"sd": np.full_like(arrays["sd"], np.nan)},
                   {"feat": np.zeros_like(arrays["feat"])}):
        with open(path, "wb") as f:
            np.savez(f, **{**arrays, **change})
        d, cached = load_or_build(small, p, tmp_path, threads=1)
        assert not cached and np.array_equal(d.sd, good.sd)
    assert cache_path(tmp_path, key) == path
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".tmp")]
