"""Reformatted slices through a plan (engine/plan_slices.py): hand-computed pixel -> LPS
answers for an axis-aligned plan, orthogonal planes that both hold an oblique plan's axis, a
bead in the CT found where the slice's mapping says it is, the edge labels."""

import numpy as np
import pytest

from engine.ct.volume import Volume
from engine.plan_slices import reformat, slice_axes
from engine.planning import s2ai_direction


def blank_ct(sp=1.0, half=120.0):
    """Soft tissue (40 HU) on a grid of ``sp`` mm voxels centred on the LPS origin."""
    n = int(round(2 * half / sp)) + 1
    aff = np.diag([sp, sp, sp, 1.0])
    aff[:3, 3] = -half
    return Volume(np.full((n, n, n), 40.0, np.float32), aff)


def test_axis_aligned_plan_known_pixels():
    # a plan straight anterior from the origin, 100 mm: the axial-oblique slice is the axial
    # plane z = 0 (columns +x = patient left, rows +y = posterior), the sagittal-oblique one
    # the plane x = 0 (columns +y, rows -z); 1 mm pixels over 160 mm: 161 px, the plan's
    # midpoint (0, -50, 0) at pixel (80, 80)
    axial, sagittal = reformat(blank_ct(), (0, 0, 0), (0, -100, 0), pixel_mm=1.0)
    assert axial.image.shape == sagittal.image.shape == (161, 161)
    assert np.allclose(axial.point(80, 80), (0, -50, 0))
    assert np.allclose(axial.point(90, 60), (10, -70, 0))          # 10 px right, 20 px up
    assert np.allclose(sagittal.point(90, 60), (0, -40, 20))
    assert np.allclose(sagittal.point(0, 0), (0, -130, 80))        # top left: anterior, superior
    assert axial.marks["entry"] == pytest.approx((80, 130)) and axial.marks["target"] == pytest.approx((80, 30))
    assert sagittal.marks["entry"] == pytest.approx((130, 80)) and sagittal.marks["target"] == pytest.approx((30, 80))
    assert axial.marks["60"] == pytest.approx((80, 70))
    assert dict(axial.labels) == {"right": "L", "left": "R", "top": "A", "bottom": "P"}
    assert dict(sagittal.labels) == {"right": "P", "left": "A", "top": "S", "bottom": "I"}
    # off-plane points: (u, v, w) back
    u, v, w = axial.pixel((10, -70, 3.5))
    assert (u, v) == pytest.approx((90, 60)) and abs(w) == pytest.approx(3.5)


@pytest.mark.parametrize("side", ["left", "right"])
def test_oblique_planes_hold_the_axis_and_are_orthogonal(side):
    entry = np.array([30.0, 40.0, 35.0]) * (1 if side == "left" else [-1, 1, 1])
    d = s2ai_direction(side, 35.0, 25.0)
    axes = slice_axes(entry, entry + 100 * d)
    (ca, ra, na), (cs, rs, ns) = axes["axial-oblique"], axes["sagittal-oblique"]
    for c, r, n in axes.values():
        assert np.allclose([c @ c, r @ r, n @ n], 1) and abs(c @ r) < 1e-12 and abs(c @ n) < 1e-12
        assert abs(d @ n) < 1e-12                                   # the axis lies in the plane
    assert abs(na @ ns) < 1e-12                                     # the planes are orthogonal
    assert abs(na[2]) > 0.8 and abs(ns[0]) > 0.5                    # near-axial, near-sagittal
    assert ca[0] > 0.5 and ra[1] > 0.5                              # left to the right, posterior down
    assert cs[1] > 0.5 and rs[2] < -0.5                             # posterior to the right, inferior down


def test_a_bead_shows_where_the_mapping_says():
    # an independent check of sampling and mapping together: a 3 mm bright bead on the plan's
    # axis, 40 mm from the entry, must be the brightest spot of both slices, at the pixel that
    # the slice's own mapping sends back to it
    vol = blank_ct(0.5, 50.0)
    entry = np.array([5.0, 30.0, 10.0])
    d = s2ai_direction("left", 33.0, 22.0)
    bead = entry + 40 * d
    c = np.round(vol.lps_to_index(bead)).astype(int)
    box = np.stack(np.meshgrid(*[np.arange(k - 5, k + 6) for k in c], indexing="ij"), -1).reshape(-1, 3)
    inside = box[np.linalg.norm(vol.index_to_lps(box) - bead, axis=1) <= 1.5]
    hu = vol.hu.copy()
    hu[tuple(inside.T)] = 2000.0
    vol = Volume(hu, vol.affine)
    for sl in reformat(vol, entry, entry + 100 * d, pixel_mm=0.5):
        img = sl.image.astype(float)
        v, u = np.unravel_index(np.argmax(img), img.shape)
        ys, xs = np.nonzero(img >= img.max() - 1)                   # the bead's plateau: its centre
        assert np.linalg.norm(sl.point(xs.mean(), ys.mean()) - bead) < 0.5, sl.name
        assert np.linalg.norm(sl.point(u, v) - bead) < 1.6, sl.name
        bu, bv, bw = sl.pixel(bead)
        assert abs(bw) < 1e-9 and np.hypot(bu - xs.mean(), bv - ys.mean()) < 1.0


def test_outside_the_ct_is_air_and_bad_plans_are_refused():
    axial, _ = reformat(blank_ct(2.0, 40.0), (0, 0, 0), (0, -100, 0), pixel_mm=1.0)
    assert axial.image[110, 80] == 77 and axial.image[0, 0] == 0    # (0, -20, 0): 40 HU tissue; air beyond the CT
    with pytest.raises(ValueError, match="coincide"):
        reformat(blank_ct(2.0, 40.0), (1, 2, 3), (1, 2, 3))
