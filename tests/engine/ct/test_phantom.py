"""The procedural pelvis phantom: geometry, HU, S2AI corridor and plans, files, cache."""

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage as ndi

from engine.ct import phantom
from engine.ct.io import load_ct
from engine.ct.phantom import (PHANTOM_LANDMARKS, build_phantom, load_or_build_phantom,
                               trajectory_angles, view_direction, view_target, write_phantom)

# DESIGN: the mean pelvis lives in ../shared/data/pelvis beside the repo (or shared/ inside it)
_ROOT = Path(__file__).resolve().parents[3]
MEAN_PELVIS = next((r / "shared" / "data" / "pelvis" for r in (_ROOT, _ROOT.parent)
                    if (r / "shared" / "data" / "pelvis").is_dir()),
                   _ROOT.parent / "shared" / "data" / "pelvis")
BONE_HU = 150.0


@pytest.fixture(scope="module")
def built():
    """The phantom at 2 mm (fast; every assertion below tolerates 2 mm voxels)."""
    return build_phantom(voxel_mm=2.0)


@pytest.fixture(scope="module")
def bone(built):
    """Bone mask (HU >= 150) with the SI joint space closed, as DESIGN's assess does."""
    vol, _ = built
    return ndi.binary_closing(vol.hu >= BONE_HU, iterations=1)


@pytest.fixture(scope="module")
def frame_voxels(built):
    """The voxels the reference frame changed: the phantom vs its anatomy alone."""
    from engine.ct.phantom_build import assemble

    hu, _ = assemble(2.0)
    return built[0].hu != hu


def _nearest(vol, mask, pts):
    ijk = np.rint(vol.lps_to_index(np.atleast_2d(pts))).astype(int)
    ok = np.all((ijk >= 0) & (ijk < np.array(vol.shape)), axis=1)
    out = np.zeros(len(ijk), bool)
    out[ok] = mask[tuple(ijk[ok].T)]
    return out


def _axis(plan):
    e, t = np.asarray(plan["entry"]), np.asarray(plan["target"])
    return e, (t - e) / np.linalg.norm(t - e), float(np.linalg.norm(t - e))


def _perp(d):
    u = np.cross(d, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def test_volume_grid_and_dtype(built, frame_voxels):
    vol, _ = built
    assert vol.hu.dtype == np.int16
    assert np.allclose(vol.affine[:3, :3], np.diag([2.0, 2.0, 2.0]))   # i->L, j->P, k->S
    assert np.allclose(vol.index_to_lps([(vol.shape[0] - 1) / 2, 0, 0])[0], 0.0)
    lo, hi = vol.corners_lps().min(0), vol.corners_lps().max(0)
    pts = np.array(list(PHANTOM_LANDMARKS.values()))
    assert np.all(pts > lo + 30) and np.all(pts < hi - 10)
    assert vol.hu.nbytes * 8 < 200e6          # at 1 mm: 8x the voxels, still < 200 MB
    away = ~(frame_voxels | frame_voxels[::-1])   # mirror-symmetric about x = 0 but for the frame
    assert np.array_equal(vol.hu[away], vol.hu[::-1][away])
    assert not np.array_equal(vol.hu, vol.hu[::-1])


def test_deterministic(built):
    again, plans = build_phantom(voxel_mm=2.0)
    assert again.content_hash() == built[0].content_hash()
    assert plans == built[1]


def test_bad_voxel_size_refused():
    with pytest.raises(ValueError, match="voxel_mm"):
        build_phantom(voxel_mm=0.1)


def test_plans_schema_and_symmetry(built):
    _, plans = built
    assert set(plans) == {"left", "right"}
    for side, p in plans.items():
        assert set(p) == {"entry", "target", "clearance_mm"}
        assert len(p["entry"]) == 3 and len(p["target"]) == 3
        assert all(isinstance(v, float) for v in p["entry"] + p["target"])
        assert p["clearance_mm"] >= 4.0           # a 7.5-9.5 mm screw fits with room
        assert np.linalg.norm(np.subtract(p["target"], p["entry"])) >= 90.0
    assert plans["left"]["entry"][0] > 0 > plans["right"]["entry"][0]   # left = +x
    assert plans["left"]["target"][0] > plans["left"]["entry"][0]       # aims laterally
    assert np.allclose(plans["right"]["entry"], np.multiply(plans["left"]["entry"], [-1, 1, 1]))


def test_plan_angles_match_s2ai_priors(built):
    # priors 30-40 deg lateral, 20-30 deg caudal; accepted here: 25-45 and 15-35
    for p in built[1].values():
        lateral, caudal = trajectory_angles(p["entry"], p["target"])
        assert 25.0 <= lateral <= 45.0
        assert 15.0 <= caudal <= 35.0


def test_entry_on_dorsal_sacrum(built, bone):
    vol, plans = built
    for p in plans.values():
        e, d, _ = _axis(p)
        assert not _nearest(vol, bone, e - 4.0 * d).any()        # behind it: soft tissue
        assert _nearest(vol, bone, e + 4.0 * d).all()            # ahead: bone
        assert -40 < vol.sample_hu(e - 4.0 * d)[0] < 100
        assert e[1] > 30.0 and 15.0 < abs(e[0]) < 40.0             # dorsal, lateral of midline


@pytest.mark.parametrize("length", [60.0, 90.0])
def test_screw_stays_in_bone_with_clearance(built, bone, length):
    vol, plans = built
    for side, p in plans.items():
        e, d, _ = _axis(p)
        u, v = _perp(d)
        s = np.arange(20.0, length + 1e-9, 1.0)
        ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        r = p["clearance_mm"]
        ring = (e + s[:, None, None] * d
                + r * (np.cos(ang)[None, :, None] * u + np.sin(ang)[None, :, None] * v))
        pts = np.concatenate([e + s[:, None] * d, ring.reshape(-1, 3)])
        inside = _nearest(vol, bone, pts)
        assert inside.all(), f"{side} {length} mm screw: {np.count_nonzero(~inside)} points out"


def test_target_inside_bone(built, bone):
    vol, plans = built
    for p in plans.values():
        assert _nearest(vol, bone, p["target"]).all()
        assert vol.sample_hu(p["target"])[0] >= BONE_HU


def test_corridor_cross_section_is_a_closed_cortical_ring(built):
    """Half-way along each plan, cortex (HU >= 1000) encloses the cancellous corridor."""
    vol, plans = built
    for side, p in plans.items():
        e, d, length = _axis(p)
        u, v = _perp(d)
        g = np.arange(-40.0, 40.0 + 1e-9, 0.5)
        U, V = np.meshgrid(g, g, indexing="ij")
        pts = e + 0.5 * length * d + U[..., None] * u + V[..., None] * v
        ijk = vol.lps_to_index(pts.reshape(-1, 3)).T
        hu = ndi.map_coordinates(vol.hu, ijk, order=0, cval=-1000).reshape(U.shape)
        c = len(g) // 2
        assert 250 <= hu[c, c] <= 400, f"{side}: corridor centre is not cancellous"
        labels, _ = ndi.label(hu < 1000)             # 4-connected non-cortex regions
        centre = labels == labels[c, c]
        edge = np.concatenate([centre[0], centre[-1], centre[:, 0], centre[:, -1]])
        assert not edge.any(), f"{side}: cortical ring around the corridor is open"
        assert centre.sum() * 0.25 > np.pi * p["clearance_mm"] ** 2   # mm^2, the lumen


def test_cortex_and_cancellous_hu(built, bone, frame_voxels):
    vol, _ = built
    hu = np.where(frame_voxels, -1000, vol.hu)              # the frame's HU are its own
    mask = hu >= BONE_HU
    depth = ndi.distance_transform_edt(mask, sampling=2.0)
    shell = mask & (depth <= 2.0)                # the outermost voxel layer: cortex
    deep = mask & (depth >= 6.0)                 # well inside: cancellous (or marrow-free)
    assert 1200 <= hu[shell].min() and hu[shell].max() <= 1600
    assert np.median(hu[shell]) == pytest.approx(1400, abs=60)
    cancellous = hu[deep & (hu < 1000)]
    assert cancellous.size > 1000
    assert 250 <= cancellous.min() and cancellous.max() <= 400
    assert set(np.unique(hu[mask] >= 1000)) == {True, False}
    assert not ((hu >= 400) & (hu < 1200)).any()  # nothing between the two bone classes


def test_soft_tissue_and_air(built):
    vol, _ = built
    assert vol.hu[0, 0, 0] == -1000 and vol.hu[-1, -1, -1] == -1000
    x = np.arange(200.0, 100.0, -1.0)            # in from the patient's left flank at z = 40
    line = vol.sample_hu(np.stack([x, np.zeros_like(x), np.full_like(x, 40.0)], 1))
    skin = int(np.argmax(line > -500))
    assert line[:skin - 2].max() < -990          # air
    assert np.median(line[skin + 3:skin + 12]) == pytest.approx(-100, abs=25)   # fat
    assert np.median(line[skin + 30:]) == pytest.approx(40, abs=20)              # muscle


def test_si_joint_space_is_soft_tissue(built):
    vol, plans = built
    e, d, _ = _axis(plans["left"])
    s = np.arange(15.0, 60.0, 0.5)
    ijk = np.rint(vol.lps_to_index(e + s[:, None] * d)).astype(int)
    hu = vol.hu[tuple(ijk.T)]                    # nearest voxel: the space is ~1 voxel wide
    assert hu.min() < BONE_HU < hu.max()         # the corridor crosses the joint space
    gap = s[hu < BONE_HU]
    assert 20.0 < gap.min() and gap.max() < 50.0


def _mean_pelvis_points():
    if not MEAN_PELVIS.is_dir():
        pytest.skip(f"mean pelvis data not found at {MEAN_PELVIS}")
    pts = {}
    for m in json.loads((MEAN_PELVIS / "landmarks.mrk.json").read_text())["markups"]:
        for cp in m["controlPoints"]:
            pts[cp["label"]] = np.asarray(cp["position"], float)
    for f in ("teardrop_left", "teardrop_right"):
        m = json.loads((MEAN_PELVIS / f"{f}.mrk.json").read_text())["markups"][0]
        ends = [np.asarray(cp["position"], float) for cp in m["controlPoints"]]
        aiis = min(ends, key=lambda p: p[1])              # the anterior end (trust coordinates)
        pts["aiis_" + ("l" if aiis[0] > 0 else "r")] = aiis
    return pts


def test_landmarks_near_mean_pelvis():
    mean = _mean_pelvis_points()
    pairs = {"asis": "asis", "sciatic_notch": "gsn", "ischial_spine": "is",
             "ischial_tuberosity": "it"}
    for ours, theirs in pairs.items():
        for side, s in (("left", "l"), ("right", "r")):
            dist = np.linalg.norm(PHANTOM_LANDMARKS[f"{ours}_{side}"] - mean[f"{s}_{theirs}"])
            assert dist < 15.0, f"{ours}_{side} is {dist:.1f} mm from the mean pelvis"
        for side, s in (("left", "l"), ("right", "r")):
            assert np.linalg.norm(PHANTOM_LANDMARKS[f"aiis_{side}"] - mean[f"aiis_{s}"]) < 15.0
    sps = (mean["l_sps"] + mean["r_sps"]) / 2
    assert np.linalg.norm(PHANTOM_LANDMARKS["pubic_symphysis"] - sps) < 15.0


def test_surface_landmarks_lie_on_bone(built, bone):
    vol, _ = built
    outside = ndi.distance_transform_edt(~bone, sampling=2.0)
    for name, p in PHANTOM_LANDMARKS.items():
        if "centre" in name:
            continue
        ijk = tuple(np.rint(vol.lps_to_index(p)).astype(int))
        assert outside[ijk] <= 4.0, f"{name} is {outside[ijk]:.1f} mm from bone"


def test_view_helpers():
    ap = view_direction("ap")
    assert np.allclose(ap, [0, 1, 0])
    inlet = view_direction("inlet")
    tilt = np.degrees(np.arccos(inlet @ ap))
    assert 12 <= tilt <= 38 and inlet[2] < 0      # caudal tilt, clinical range
    for side, sign in (("left", 1), ("right", -1)):
        td = view_direction("teardrop", side)
        assert np.isclose(np.linalg.norm(td), 1.0)
        assert td[1] > 0 and td[2] > 0 and sign * td[0] < 0   # from anterior-inferior-lateral
        assert np.allclose(td, -phantom.corridor_direction(side))
        assert np.all(np.abs(view_target("teardrop", side)) < 150)
    with pytest.raises(ValueError):
        view_direction("lateral")


def test_write_phantom_files(tmp_path):
    paths = write_phantom(tmp_path / "p.nii.gz", voxel_mm=4.0)
    assert paths == {"ct": tmp_path / "p.nii.gz", "plans": tmp_path / "p.plans.json",
                     "left": tmp_path / "p.left.mrk.json", "right": tmp_path / "p.right.mrk.json",
                     "marker": tmp_path / "p.marker.json"}
    assert all(p.is_file() for p in paths.values())
    assert sorted(f.name for f in tmp_path.iterdir()) == sorted(p.name for p in paths.values())
    plans = json.loads(paths["plans"].read_text())
    assert plans == build_phantom(voxel_mm=4.0)[1]
    for side in ("left", "right"):
        doc = json.loads(paths[side].read_text())
        assert "markups-schema-v1.0.3" in doc["@schema"]
        (m,) = doc["markups"]
        assert m["type"] == "Line" and m["coordinateSystem"] == "LPS"
        cps = m["controlPoints"]
        assert [c["label"] for c in cps] == ["entry", "target"]
        assert np.allclose(cps[0]["position"], plans[side]["entry"])
        assert np.allclose(cps[1]["position"], plans[side]["target"])
    ct = load_ct(paths["ct"])
    ref, _ = build_phantom(voxel_mm=4.0)
    assert np.allclose(ct.affine, ref.affine) and np.array_equal(ct.hu, ref.hu)


def test_write_phantom_refuses_other_extensions(tmp_path):
    with pytest.raises(ValueError, match=".nii"):
        write_phantom(tmp_path / "p.nrrd", voxel_mm=4.0)


def test_cache_hit_does_not_rebuild(tmp_path, monkeypatch):
    vol1, plans1 = load_or_build_phantom(tmp_path, voxel_mm=4.0)
    (cached,) = list(tmp_path.glob("*.npz"))
    stamp, builds = cached.stat().st_mtime_ns, phantom.build_count()
    vol2, plans2 = load_or_build_phantom(tmp_path, voxel_mm=4.0)
    assert phantom.build_count() == builds and cached.stat().st_mtime_ns == stamp
    assert vol2.content_hash() == vol1.content_hash() and plans2 == plans1
    assert not list(tmp_path.glob(".tmp*"))
    monkeypatch.setattr(phantom, "PHANTOM_VERSION", "pelvis-test")
    load_or_build_phantom(tmp_path, voxel_mm=4.0)
    assert phantom.build_count() == builds + 1
    assert len(list(tmp_path.glob("*.npz"))) == 2


def test_cache_survives_a_corrupt_file(tmp_path):
    vol, _ = load_or_build_phantom(tmp_path, voxel_mm=4.0)
    (cached,) = list(tmp_path.glob("*.npz"))
    cached.write_bytes(b"not a zip")
    again, _ = load_or_build_phantom(tmp_path, voxel_mm=4.0)
    assert again.content_hash() == vol.content_hash()
