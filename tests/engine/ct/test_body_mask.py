"""The body without the table (known answers on a synthetic CT with a ribbed table)."""

import numpy as np

from engine.ct.body_mask import body_mask, downsample, surface_volume


def table_ct(gap_mm=6.0, bridge=True):
    """2 mm voxels, LPS axes: an elliptic body (soft tissue, a bone rod inside, lungs of air)
    lying on a table below it (posterior = +y is up: the table at larger y... here the table
    sits at y > body) with metal rails and ribs of 800 HU, a cushion bridging the gap."""
    n = (120, 100, 40)
    hu = np.full(n, -1000.0, np.float32)
    i, j, k = np.ogrid[:n[0], :n[1], :n[2]]
    body = ((i - 60) / 45.0) ** 2 + ((j - 45) / 30.0) ** 2 <= 1.0
    hu[np.broadcast_to(body, n)] = 40.0
    hu[np.broadcast_to(((i - 60) / 8.0) ** 2 + ((j - 45) / 8.0) ** 2 <= 1.0, n)] = 700.0   # bone rod
    lung = ((i - 40) / 10.0) ** 2 + ((j - 40) / 8.0) ** 2 <= 1.0
    hu[np.broadcast_to(lung, n)] = -850.0                                              # air inside
    top = 45 + 30 + int(round(gap_mm / 2))                      # the table's first row (y index)
    hu[:, top, :] = hu[:, top + 6, :] = 300.0                   # carbon skins (2 mm) over ...
    hu[:, top + 1:top + 6, :] = -900.0                          # ... a foam core
    hu[::8, top:top + 7, :] = 800.0                             # ribs, 2 mm
    hu[[5, 6, 113, 114], top:top + 8, :] = 1200.0               # rails: 4 x 16 mm
    if bridge:
        hu[56:62, 74:top, :] = 0.0                              # a cushion, 12 mm wide, touching both
    aff = np.diag([2.0, 2.0, 2.0, 1.0])
    return hu, aff, top


def test_the_table_is_not_body_and_the_bone_stays():
    hu, aff, top = table_ct()
    m = body_mask(hu, (2, 2, 2))
    assert m[60, 45, 20] and m[60, 45 - 28, 20]                # the body, the bone rod and the skin
    assert m[40, 40, 20]                                        # the lung (air inside) is body
    assert not m[:, top:, :].any()                              # no table, no rails, no ribs
    i, j, _ = np.ogrid[:hu.shape[0], :hu.shape[1], :hu.shape[2]]
    ellipse = np.broadcast_to(((i - 60) / 45.0) ** 2 + ((j - 45) / 30.0) ** 2 <= 1.0, hu.shape)
    iou = (m & ellipse).sum() / (m | ellipse).sum()
    assert iou > 0.97, iou                                      # the body, its lung filled, nothing else


def test_surface_volume_keeps_bone_removes_table_rails():
    hu, aff, top = table_ct()
    v, a = surface_volume(hu, aff, voxel_mm=2.0)
    assert np.allclose(a, aff) and v.shape == hu.shape
    assert v[60, 45, 20] == 700.0                               # the patient's bone is still bone
    assert (v[:, top:, :] == -1000.0).all()                     # the ribbed wall is gone


def test_downsample_block_centres():
    hu = np.arange(4 * 4 * 2, dtype=np.float32).reshape(4, 4, 2)
    aff = np.diag([0.5, 0.5, 1.0, 1.0])
    v, a = downsample(hu, aff, voxel_mm=1.0)
    assert v.shape == (2, 2, 2) and v[0, 0, 0] == hu[:2, :2, 0].mean()
    assert np.allclose(a[:3, 3], [0.25, 0.25, 0.0]) and np.allclose(np.diag(a)[:3], [1.0, 1.0, 1.0])
