"""The console shell: title notice, 3D bone surface really rendered, camera presets, banners."""

from pathlib import Path

import numpy as np
import pytest

from console.app import make_app
from console.main_window import MainWindow
from console.screenshot import grab_window, vtk_pixels
from console.vtk_util import bone_surface, polydata_points
from engine.config import load_config
from engine.ct.source import LoadedCT
from engine.ct.volume import Volume

ROOT = Path(__file__).resolve().parents[2]


def ellipsoid_volume():
    """An ellipsoid of 'bone' centred at LPS (10, -20, 30), semi-axes 50/30/40 mm, 2 mm voxels."""
    i, j, k = np.mgrid[0:60, 0:40, 0:50].astype(float)
    aff = np.diag([2.0, 2.0, 2.0, 1.0])
    aff[:3, 3] = [10 - 59, -20 - 39, 30 - 49]
    xyz = np.stack([i, j, k], -1) @ aff[:3, :3].T + aff[:3, 3]
    d = ((xyz - [10, -20, 30]) / [50, 30, 40]) ** 2
    hu = np.where(d.sum(-1) < 1, 900.0, -1000.0).astype(np.float32)
    return Volume(hu, aff)


@pytest.fixture
def window(qtbot):
    make_app()
    w = MainWindow(load_config(ROOT / "config" / "default.yaml"))
    qtbot.addWidget(w)
    w.show()
    w.view3d.start()
    yield w
    w.view3d.close_vtk()


def test_title_says_research_use_only(window):
    assert "Research use only" in window.windowTitle()


def test_bone_surface_lies_in_lps_where_the_bone_is():
    vol = ellipsoid_volume()
    pts = polydata_points(bone_surface(vol.hu, vol.affine, 200.0, max_voxel_mm=2.0))
    assert len(pts) > 100
    # every surface point lies near the ellipsoid's surface, in LPS mm (affine applied)
    d = np.sqrt((((pts - [10, -20, 30]) / [50, 30, 40]) ** 2).sum(1))
    assert np.abs(d - 1).max() < 0.1
    assert np.allclose(pts.mean(0), [10, -20, 30], atol=2.0)


def test_3d_view_renders_the_surface(window, qtbot):
    before = vtk_pixels(window.view3d.render_window)
    vol = ellipsoid_volume()
    window.on_ct_loaded(LoadedCT(vol, None, "test"))
    window.on_surface(bone_surface(vol.hu, vol.affine))
    after = vtk_pixels(window.view3d.render_window)
    assert before.reshape(-1, 3).std(0).max() < 1.0   # empty scene: uniform background
    assert after.reshape(-1, 3).std(0).max() > 10.0    # the bone is drawn
    # the bone is light on the dark background, roughly in the middle of the view
    h, w, _ = after.shape
    assert after[h // 2 - 10:h // 2 + 10, w // 2 - 10:w // 2 + 10].mean() > 100
    window.preset_buttons["Lateral"].click()
    lateral = vtk_pixels(window.view3d.render_window)
    assert np.abs(lateral.astype(int) - after.astype(int)).mean() > 1.0   # the camera moved
    shot = grab_window(window, [window.view3d])
    assert shot.width() == window.width()


def test_failed_ct_shows_the_reason(window):
    window.on_ct_failed("CT not loaded: /x/ct.nii.gz: file not found")
    assert window.banner.isVisible() and "file not found" in window.banner.text()
