"""DICOM X-ray geometry rules with known answers: detector frame, intrinsics, positioner angles."""

import numpy as np
import pytest

from engine.geometry import RigidTransform, rotation_about
from engine.xray.dicom_geometry import (angle_between_deg, detector_spacing, intrinsics_from_tags,
                                        positioner_direction, undo_field_of_view)
from engine.xray.positioner_check import PositionerCheck


def test_positioner_directions_known_answers():
    assert np.allclose(positioner_direction(0, 0), [0, -1, 0])          # detector over the chest (anterior)
    assert np.allclose(positioner_direction(90, 0), [1, 0, 0])          # LAO 90: patient left
    assert np.allclose(positioner_direction(-90, 0), [-1, 0, 0])        # RAO 90: patient right
    assert np.allclose(positioner_direction(0, 90), [0, 0, 1])          # cranial 90
    assert angle_between_deg(positioner_direction(30, 0), positioner_direction(0, 0)) == pytest.approx(30)
    assert angle_between_deg(positioner_direction(0, -25), positioner_direction(0, 0)) == pytest.approx(25)


def test_spacing_and_intrinsics():
    assert detector_spacing([0.3, 0.2], 0) == (0.2, 0.3)                # (u = column, v = row)
    assert detector_spacing([0.3, 0.2], 90) == (0.3, 0.2)
    K = intrinsics_from_tags(1000.0, (0.2, 0.25), 100, 80)
    assert np.allclose(K, [[5000, 0, 49.5], [0, 4000, 39.5], [0, 0, 1]])
    with pytest.raises(ValueError):
        intrinsics_from_tags(0.0, (0.2, 0.2), 10, 10)


def test_undo_field_of_view_round_trips_every_case():
    D = np.arange(12).reshape(3, 4)
    for rot in (0, 90, 180, 270):
        for flip in (False, True):
            stored = np.rot90(D, k=-rot // 90)
            if flip:
                stored = stored[:, ::-1]
            assert np.array_equal(undo_field_of_view(stored, rot, flip), D)
    with pytest.raises(ValueError):
        undo_field_of_view(D, 45, False)


def test_positioner_check_compares_the_turn_between_shots():
    chk = PositionerCheck(tolerance_deg=5.0)
    base = RigidTransform.from_rt(np.eye(3), [0, 0, 0])
    assert chk.check([0.0, 0.0], base) is None                         # the first shot: nothing to compare
    turned = RigidTransform.from_rt(rotation_about([0, 1, 0], 30.0), [0, 0, 0])
    assert chk.check([30.0, 0.0], turned) is None                      # both turned 30 degrees
    same = RigidTransform.from_rt(rotation_about([0, 1, 0], 30.0), [0, 0, 0])
    w = chk.check([50.0, 0.0], same)                                   # the file says 20 more, the tracker 0
    assert w is not None and "20.0°" in w and "0.0°" in w
