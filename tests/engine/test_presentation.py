"""What the panels are handed: the frustum's corners, the display transform and edge labels (known answers)."""

import numpy as np

from engine.config import ImageTransform
from engine.geometry import RigidTransform, intrinsics, look_at
from engine.presentation import detector_corners, frustum, present, reanchored


def test_detector_corners_known_answer():
    K = intrinsics(1000.0, 49.5, 49.5)           # 100 px, f = 1000 px
    T = look_at([0, 0, 0], [0, 0, 1], up_hint=[0, -1, 0])   # source frame = CT frame
    c = detector_corners(T, K, 100, 100, 1000.0)
    # edges at u = -0.5 and 99.5: x = (u - 49.5) / 1000 * 1000 mm = -50 and +50
    assert np.allclose(c, [[-50, -50, 1000], [50, -50, 1000], [50, 50, 1000], [-50, 50, 1000]])


def test_frustum_of_a_source_moved_in_the_ct():
    K = intrinsics(1000.0, 49.5, 49.5)
    T = RigidTransform.from_rt(np.eye(3), [10.0, 20.0, 30.0])
    f = frustum(T, K, 100, 100, 1020.0)
    assert np.allclose(f.source, [10, 20, 30])
    # at 1020 mm the half-width is 50 px * 1020 / 1000 = 51 mm
    assert np.allclose(f.corners[0], [10 - 51, 20 - 51, 30 + 1020])
    # the short cone runs 45 % to 80 % of the way: 459 mm (half-width 22.95) to 816 mm (40.8)
    assert np.allclose(f.near[2], [10 + 22.95, 20 + 22.95, 30 + 459])
    assert np.allclose(f.far[0], [10 - 40.8, 20 - 40.8, 30 + 816])
    assert frustum(None, K, 100, 100, 1020.0) is None


def test_present_flips_the_picture_and_moves_the_labels_with_it():
    # an AP-like view: source anterior looking posterior (+y); this look_at puts image +u
    # along LPS -x (the patient's right) and +v along +z
    T = look_at([0, -600, 0], [0, 0, 0], up_hint=[0, 0, -1])
    assert np.allclose(T.R[:, 0], [-1, 0, 0]) and np.allclose(T.R[:, 1], [0, 0, 1])
    img = np.zeros((4, 6), np.uint8)
    img[0, 0] = 255
    p = present(img, T, intrinsics(100, 2.5, 1.5), ImageTransform(), 1000.0)
    assert p.shown[0, 0] == 255 and p.labels["right"] == "R" and p.labels["left"] == "L"
    assert p.labels["bottom"] == "S" and p.labels["top"] == "I"
    flipped = present(img, T, intrinsics(100, 2.5, 1.5), ImageTransform(flip_horizontal=True), 1000.0)
    assert flipped.shown[0, 5] == 255 and flipped.labels["right"] == "L" and flipped.labels["left"] == "R"
    assert not flipped.shown.flags.writeable
    assert present(img, None, intrinsics(100, 2.5, 1.5), ImageTransform(), 1000.0).labels is None


def test_reanchored_shots_follow_a_new_registration():
    """Source at the marker's origin looking along +z; the CT 10 mm to the marker's +x
    (T_P_Pre: translation +10 x) puts the source at x = -10 in the CT; unanchored shots are
    left out; an unknown registration takes the pose in the CT away."""
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Shot:
        display: np.ndarray
        K: np.ndarray
        T_P_source: object
        T_pre_source: object = None
        shown: object = None
        labels: object = None
        frustum: object = None
        refreshed: bool = False

    K = intrinsics(1000.0, 49.5, 49.5)
    img = np.zeros((100, 100), np.uint8)
    shots = {"1": Shot(img, K, np.eye(4)), "2": Shot(img, K, None)}
    moved = reanchored(shots, RigidTransform.from_rt(np.eye(3), [10.0, 0.0, 0.0]), ImageTransform(), 1000.0)
    assert list(moved) == ["1"] and moved["1"].refreshed
    assert np.allclose(np.asarray(moved["1"].T_pre_source)[:3, 3], [-10, 0, 0])
    assert np.allclose(moved["1"].frustum.corners[0], [-10 - 50, -50, 1000])
    assert moved["1"].labels is not None and shots["1"].T_pre_source is None          # a copy
    gone = reanchored(moved, None, ImageTransform(), 1000.0)["1"]
    assert gone.T_pre_source is None and gone.labels is None and gone.frustum is None
